"""A checkpoint does not change the run: the same seed gives the same losses and evaluations with
or without ``--checkpoint-every``, and a run killed after a checkpoint and resumed continues with
exactly the uninterrupted run's numbers, whether the checkpoint fell inside an episode or right
after one ended (single env and a 2-worker AsyncVectorEnv). A run stopped by SIGINT or SIGTERM
writes a checkpoint, prints the command that resumes it and exits with 0; resumed, it ends with
the uninterrupted run's model. Bad arguments stop a run in one line, before any folder is made.

One agent of each family: HACMan (TD3), HySAC (SAC), Diff-HySAC (a chain).
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import load_agent, small_args

from nonprehensile_rl.run import Run

FAMILIES = ["hacman", "hysac", "diff_hysac"]
RUN = dict(total_timesteps=150, learning_starts=40, utd=0.25, eval_every=60)


def keep_every_checkpoint(monkeypatch, folder: Path) -> list[Path]:
    """Copy each checkpoint a run writes to ``folder`` (the run overwrites its own): returns the list
    the copies are appended to."""
    kept, write = [], Run.checkpoint

    def checkpoint(self):
        write(self)
        kept.append(folder / f"checkpoint_{self.global_step}.pt")
        shutil.copy(Path(self.run_dir) / "checkpoint.pt", kept[-1])

    monkeypatch.setattr(Run, "checkpoint", checkpoint)
    return kept


def evaluations(result) -> list:
    return [(step, {s: (r["success"], r["distance"]) for s, r in res.items()}) for step, res in result["eval"]]


@pytest.mark.slow
@pytest.mark.parametrize("name", FAMILIES)
def test_checkpoints_change_no_number_and_a_resume_continues_the_run(name, tmp_path, monkeypatch):
    agent = load_agent(name)
    monkeypatch.chdir(tmp_path)
    plain = agent.train(small_args(agent, **RUN))
    kept = keep_every_checkpoint(monkeypatch, tmp_path)
    checked = agent.train(small_args(agent, checkpoint_every=7, **RUN))
    assert checked["losses"] == plain["losses"] and len(plain["losses"]) >= 20
    assert evaluations(checked) == evaluations(plain)
    # resume from a checkpoint inside an episode and from one right after an episode ended
    states = {p: torch.load(p, weights_only=False) for p in kept}
    inside = next(p for p, s in states.items() if not s["prev_done"].any() and s["num_updates"] > 3)
    after_done = next(p for p, s in states.items() if s["prev_done"].any() and s["num_updates"] > 3)
    for path in (inside, after_done):
        resumed = agent.train(small_args(agent, resume=str(path), **RUN))
        at = states[path]["num_updates"]
        assert resumed["losses"] == [r for r in plain["losses"] if r["update"] > at], path.name
        assert evaluations(resumed)[-1] == evaluations(plain)[-1]


@pytest.mark.slow
def test_a_two_worker_run_resumed_in_a_fresh_process_is_the_run_without_checkpoints(tmp_path, monkeypatch):
    """AsyncVectorEnv workers: each worker's snapshot (physics, episode, generator, wrappers) is
    collected into the checkpoint and restored into the new workers of another interpreter."""
    agent = load_agent("hysac")
    monkeypatch.chdir(tmp_path)
    kw = dict(RUN, num_envs=2, buffer_size=48)
    plain = agent.train(small_args(agent, **kw))
    kept = keep_every_checkpoint(monkeypatch, tmp_path)
    agent.train(small_args(agent, checkpoint_every=16, **kw))
    path = kept[len(kept) // 2]
    at = torch.load(path, weights_only=False)["num_updates"]
    code = (
        "import json, sys; sys.path.insert(0, %r)\n"
        "from conftest import load_agent, small_args\n"
        "agent = load_agent('hysac')\n"
        "out = agent.train(small_args(agent, resume=%r, **%r))\n"
        "print(json.dumps(out['losses']))\n"
    ) % (str(Path(__file__).parent), str(path), kw)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=tmp_path)
    resumed = json.loads(out.stdout.strip().splitlines()[-1])
    after = [r for r in plain["losses"] if r["update"] > at]
    assert len(after) >= 5 and resumed == json.loads(json.dumps(after))


def test_a_checkpoint_without_env_snapshots_is_refused_in_one_line(tmp_path):
    """A checkpoint of the format before env snapshots cannot be resumed as the run it was: the
    command line says so in one line, before any folder is made."""
    old = tmp_path / "old_format.pt"
    torch.save({"args": {"seed": 1}, "run_name": "old", "global_step": 10}, old)
    out = subprocess.run([sys.executable, str(AGENTS / "hacman.py"), "--resume", str(old)], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 1 and out.stderr.splitlines() == [
        f"error: --resume: {old} is not a checkpoint this version resumes (no env snapshots)"
    ]
    assert not (tmp_path / "runs").exists()


# ---------------------------------------------------------------------- stopped by a signal
AGENTS = Path(__file__).resolve().parents[1] / "agents"
SHORT = ["--env-id", "PoseAlignCubePlanar-v0", "--net", "tiny", "--num-points", "64", "--camera-resolution", "64",
         "--total-timesteps", "150", "--learning-starts", "40", "--utd", "0.25", "--batch-size", "16",
         "--eval-every", "60", "--eval-episodes", "2", "--log-every", "5", "--torch-threads", "1", "--no-cuda"]  # fmt: skip
"""A short run of an agent's command line (the test setting of conftest.small_args)."""

SIGNALLED = """
import os, signal, sys
sys.argv = [{agent!r}, *{argv!r}]
from nonprehensile_rl import cli
from nonprehensile_rl.run import Run
import agents.{name} as agent
step = Run.step

def step_then_signal(self, location, motion):
    step(self, location, motion)
    if self.global_step == {at}:  # a real signal, at a step the test chooses
        os.killpg(os.getpgrp(), {signum}) if {group} else os.kill(os.getpid(), {signum})

Run.step = step_then_signal
cli.main(agent.train, agent.Args)
"""


def final_model(run_dir: Path, name: str) -> dict:
    model = torch.load(run_dir / f"{name}.cleanrl_model", weights_only=False)
    return {k: v for k, v in model.items() if k != "args"}


@pytest.mark.slow
@pytest.mark.parametrize(("signum", "group", "workers"), [(signal.SIGINT, True, 1), (signal.SIGTERM, False, 2),
                                                          (signal.SIGINT, True, 2)])  # fmt: skip
def test_a_signalled_run_checkpoints_says_how_to_resume_and_resumed_ends_as_the_run_without_it(
    signum, group, workers, tmp_path
):
    """SIGINT (Ctrl-C, which reaches the terminal's whole process group, the env workers too) or
    SIGTERM in the middle of a run: a checkpoint, the one command that resumes it, exit status 0
    and no traceback; that command, run as printed, ends with the final model of the run that was
    never stopped, weight for weight."""
    name, argv = "hysac", [*SHORT, "--num-envs", str(workers)]
    repo, here = AGENTS.parent, tmp_path / "stopped"
    (tmp_path / "plain").mkdir(), here.mkdir()
    plain = subprocess.run([sys.executable, str(AGENTS / f"{name}.py"), *argv], cwd=tmp_path / "plain",
                           capture_output=True, text=True, timeout=900)  # fmt: skip
    assert plain.returncode == 0, plain.stderr[-3000:]
    (plain_dir,) = list((tmp_path / "plain" / "runs").iterdir())
    code = SIGNALLED.format(agent=str(AGENTS / f"{name}.py"), argv=argv, name=name, at=80, signum=int(signum),
                            group=group)  # fmt: skip
    stopped = subprocess.run([sys.executable, "-c", code], cwd=here, capture_output=True, text=True,
                             timeout=900, start_new_session=True, env={**os.environ, "PYTHONPATH": str(repo)})  # fmt: skip
    assert stopped.returncode == 0, stopped.stderr[-3000:]
    assert "Traceback" not in stopped.stderr, stopped.stderr[-3000:]
    lines = stopped.stdout.splitlines()
    said = next(i for i, line in enumerate(lines) if line.startswith(f"{signal.Signals(signum).name} at env step 80 of 150"))
    command = shlex.split(lines[said + 1])
    (run_dir,) = list((here / "runs").iterdir())
    assert command[2:] == ["--resume", f"runs/{run_dir.name}/checkpoint.pt"] and (run_dir / "checkpoint.pt").is_file()
    assert not (run_dir / f"{name}.cleanrl_model").exists()  # stopped: no final model yet
    resumed = subprocess.run([sys.executable, *command[1:]], cwd=here, capture_output=True, text=True,
                             timeout=900)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    got, want = final_model(run_dir, name), final_model(plain_dir, name)
    assert got.keys() == want.keys()
    for net in want:
        for key, tensor in want[net].items():
            assert torch.equal(got[net][key], tensor), (net, key)


@pytest.mark.parametrize(("flags", "said"), [
    (["--env-id", "Nope-v0"], "error: --env-id: unknown id 'Nope-v0'; allowed: PoseAlign6D-v0, "),
    (["--preset", "gpu"], "error: --preset must be one of paper, cpu, got 'gpu'"),
    (["--object-set", "nope"], "error: --object-set: 'nope' is neither a folder nor one of the installed sets "),
])  # fmt: skip
def test_an_invalid_argument_is_a_one_line_error_before_any_folder_is_made(flags, said, tmp_path):
    out = subprocess.run([sys.executable, str(AGENTS / "hysac.py"), *flags], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert out.returncode == 1 and len(out.stderr.splitlines()) == 1 and out.stderr.startswith(said), out.stderr
    assert list(tmp_path.iterdir()) == []


def test_an_evaluation_only_run_makes_no_folder(tmp_path, monkeypatch):
    """A run folder exists once something is in it: evaluating a policy writes nothing there."""
    agent = load_agent("hacman")
    monkeypatch.chdir(tmp_path)
    result = agent.train(small_args(agent, eval_only=True, eval_episodes=1))
    assert result["eval"] and not Path(result["run_dir"]).exists() and list(tmp_path.iterdir()) == []
