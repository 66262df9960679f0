"""A checkpoint does not change the run: the same seed gives the same losses and evaluations with
or without ``--checkpoint-every``, and a run killed after a checkpoint and resumed continues with
exactly the uninterrupted run's numbers, whether the checkpoint fell inside an episode or right
after one ended (single env and a 2-worker AsyncVectorEnv). A checkpoint of the earlier format
(no env snapshots) still resumes, under the rule it was written with.

One agent of each family: HACMan (TD3), HySAC (SAC), Diff-HySAC (a chain).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import load_agent, small_args

from nonprehensile_rl.run import Run

FAMILIES = ["hacman", "hysac", "diff_hysac"]
RUN = dict(total_timesteps=150, learning_starts=40, utd=0.25, eval_every=60)
OLD_FORMAT = ("env_snapshots", "obs", "prev_done", "episode_stats")  # what the earlier checkpoints lacked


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


@pytest.mark.slow
def test_a_checkpoint_of_the_earlier_format_resumes_under_its_rule(tmp_path, monkeypatch):
    """A checkpoint without env snapshots (written before they existed) resumes by resetting the
    envs with the seed derived from its step, as it always did, and every later checkpoint of that
    run keeps that rule (no snapshot), so that a second kill and resume still gives that run's
    numbers; the hyperparameters say which rule a run used (the ledgers record it)."""
    agent = load_agent("hacman")
    monkeypatch.chdir(tmp_path)
    kept = keep_every_checkpoint(monkeypatch, tmp_path)
    agent.train(small_args(agent, checkpoint_every=50, **RUN))
    old = tmp_path / "old_format.pt"
    state = torch.load(kept[0], weights_only=False)
    torch.save({k: v for k, v in state.items() if k not in OLD_FORMAT}, old)
    kept.clear()
    continued = agent.train(small_args(agent, resume=str(old), checkpoint_every=50, **RUN))
    written = list(kept)  # by the resumed run: in the format it resumed from
    assert written and all("env_snapshots" not in torch.load(p, weights_only=False) for p in written)
    again = agent.train(small_args(agent, resume=str(old), checkpoint_every=50, **RUN))
    assert again["losses"] == continued["losses"] and len(continued["losses"]) >= 10
    second = written[0]
    at = torch.load(second, weights_only=False)["num_updates"]
    resumed = agent.train(small_args(agent, resume=str(second), checkpoint_every=50, **RUN))
    assert resumed["losses"] == [r for r in continued["losses"] if r["update"] > at]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = sorted(Path(continued["run_dir"]).glob("events.out.tfevents.*"))
    texts = []
    for e in events:
        acc = EventAccumulator(str(e), size_guidance={"tensors": 0})
        acc.Reload()
        texts += [t.tensor_proto.string_val[0].decode() for t in acc.Tensors("hyperparameters/text_summary")]
    assert "|checkpoint_rule|snapshot|" in texts[0] and "|checkpoint_rule|reset|" in texts[-1]
