"""The learning evidence: the reference agents on a task, several seeds each, then one plot.

Each run is the agent script itself (``python agents/<agent>.py --preset cpu --seed S ...``), so
the figures are those of the files a user runs; TensorBoard runs go to ``runs/``. Afterwards
``scripts/plot_curves.py`` draws success vs env steps (mean and band over seeds) beside the
scripted pusher and the random policy, and a summary (budget, wall time, env steps/s,
updates/s, final success per seed) is printed.

runs/ does not outlive the machine it was written on, and a run of the slower agents takes longer
than one working session on a 2-core machine, so the seeds of one plot are finished on different
days and machines. Every collection therefore also merges its records into the committed ledger
``docs/results/learning_<env_id>.json`` (``merge_records``): the record of each (agent, seed,
precision) (``run_key``; bf16 or fp32, as the CPU gives the preset: README), its
evaluation series included, stays there after its TensorBoard files are gone, and the table and
the plot are made from the ledger, which also keeps the random policy's level. Runs collected
before the ledgers existed are not in them.

    # the CPU setting of the README on the cube (2 runs at once on 2 cores; run it again
    # after a kill: finished runs are skipped, killed ones resume from their checkpoint)
    python benchmarks/learning.py --agents hacman hysac --seeds 1 2 3 --env-id PoseAlignCubePlanar-v0
    # then all train objects, planar goals, with the same budget
    python benchmarks/learning.py --agents hacman hysac --seeds 1 2 3 --env-id PoseAlignPlanar-v0
    # summarise and plot what is in runs/ and the ledger (launches nothing)
    python benchmarks/learning.py --collect --env-id PoseAlignCubePlanar-v0
    # only the random policy's level (100 episodes)
    python benchmarks/learning.py --random-baseline --env-id PoseAlignCubePlanar-v0
    # any agent flag after "--", e.g. a shorter budget (say so beside every figure)
    python benchmarks/learning.py --seeds 1 -- --total-timesteps 20000
    # the same runs as Ray tasks, each retried from its checkpoint if its process dies
    python benchmarks/learning.py --env-id PoseAlign6D-v0 --launcher ray --jobs 2

The runs are ``TrainJob``s launched by ``benchmarks/launchers.py`` (``benchmarks/table1.py``
launches the same jobs): the command of a run is built when it starts (``TrainJob.command``): a run
whose final model exists is skipped, one with a checkpoint resumes from it, one whose process is
alive (launched by another command) is not started twice.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks import launchers
from benchmarks.common import HYBRID_AGENTS, ROOT, cpu_name, read_ledger, run_key
from benchmarks.pipeline.ledger import update_ledger


def random_policy_success(
    env_id: str, num_points: int, episodes: int, seed: int = 100_000
) -> tuple[float, float]:
    """Success rate and mean final distance of uniformly random pokes (location and motion)."""
    import gymnasium as gym

    import nonprehensile_gym  # noqa: F401

    env = gym.make(env_id, num_points=num_points)
    rng = np.random.default_rng(seed)
    success, distance = [], []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        done = False
        while not done:
            action = {
                "location": int(rng.integers(num_points)),
                "motion": rng.uniform(-1, 1, 3).astype(np.float32),
            }
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        success.append(float(info["is_success"]))
        distance.append(float(info["distance"]))
    env.close()
    return float(np.mean(success)), float(np.mean(distance))


def eval_episodes(env_id: str, extra: list[str] = ()) -> int:
    """Evaluation episodes per split: the CPU preset's 20, or one per train object where the task
    has more (PoseAlignPlanar-v0: 32), so that every train object is evaluated. The object set is
    the task's, or the one an ``--object-set`` among the agent's extra arguments names."""
    from nonprehensile_gym.objects import load_object_set
    from nonprehensile_gym.registration import ENV_IDS

    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--object-set", default=ENV_IDS[env_id].get("object_set", "procedural44"))
    object_set = parser.parse_known_args(list(extra))[0].object_set
    return max(20, len(load_object_set(object_set).names("train")))


def read_run(run: Path, series_tags: tuple[str, ...] = ()) -> dict:
    """Final evaluation, rates and wall time of one run folder (all its TensorBoard files).

    ``series_tags``: scalar tags whose whole series the record also holds, as
    ``record["series"][tag] = [[step, value], ...]`` in step order (a step logged again after a
    resume: the later file's value, as for the evaluation series).

    A resumed run appends a new event file to the same folder; its wall time is the sum over
    files of (last event - first event), so the time between a kill and the resume is not
    counted. ``precision`` is the learner's, from the hyperparameters text that each file starts
    with: that of the last file, the precision the run ended in (the one its saved model has, as
    ``final_eval.py`` reads it), should a resume have switched it. ``torch_threads`` comes from the
    same table (0: torch's default; None: a table without the row): the thread count splits
    torch's reductions differently, so the same seed at another count is another run, equal in
    distribution, not bit for bit (the README's "Reproducibility" paragraph).
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    record: dict = {"run": run.name, "wall_time_s": 0.0}
    threads = None  # the last file's
    rows: dict[str, str] = {}  # the last file's hyperparameters table
    versions: list[str] = []  # the code each event file ran (a resume may run newer code)
    precisions: list[str] = []  # of each event file, in order: a resume may give --bf16 or --no-bf16
    last: dict = {}
    series: dict[int, float] = {}  # eval step -> success; a step logged again after a resume: the later file's
    extra: dict[str, dict[int, float]] = {tag: {} for tag in series_tags}  # the same rule
    for events in sorted(run.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0, "tensors": 0})
        acc.Reload()
        if "hyperparameters/text_summary" in acc.Tags()["tensors"]:
            text = acc.Tensors("hyperparameters/text_summary")[-1].tensor_proto.string_val[0].decode()
            precisions.append(precision_of(text))
            rows = hyperparameter_rows(text)
            threads = rows.get("torch_threads")
            version = rows.get("code_version", "not recorded")
            if version not in versions:
                versions.append(version)
        times = [e.wall_time for tag in acc.Tags()["scalars"] for e in acc.Scalars(tag)]
        if times:
            record["wall_time_s"] += max(times) - min(times)
        for tag in acc.Tags()["scalars"]:
            e = acc.Scalars(tag)[-1]
            if tag not in last or e.step >= last[tag][0]:
                last[tag] = (e.step, e.value)
        if "eval/train_success_rate" in acc.Tags()["scalars"]:
            series.update((e.step, e.value) for e in acc.Scalars("eval/train_success_rate"))
        for tag in series_tags:
            if tag in acc.Tags()["scalars"]:
                extra[tag].update((e.step, e.value) for e in acc.Scalars(tag))
    record["wall_time_s"] = round(record["wall_time_s"], 1)
    if not precisions:
        raise ValueError(f"run: {run} has no 'hyperparameters' text, which every agent writes first")
    if len(set(precisions)) > 1:
        print(f"{run.name}: resumed in another precision ({' then '.join(precisions)}); recorded as {precisions[-1]}")
    record["precision"] = precisions[-1]
    record["torch_threads"] = int(threads) if threads is not None else None
    # reproducing a record needs the code and the checkpoint interval: under the "reset" rule (all
    # runs before env snapshots existed) a checkpoint cut the running episodes, so the interval
    # is part of the run's numbers; under "snapshot" it is not
    every = int(rows.get("checkpoint_every", 0))
    record["checkpoint_every"] = every
    record["checkpoint_rule"] = rows.get("checkpoint_rule", "reset" if every else "none")
    record["code_version"] = versions
    for key, tag in (
        ("final_eval_success", "eval/train_success_rate"),
        ("final_eval_distance_m", "eval/train_final_distance"),
        ("final_unseen_instance_success", "eval/unseen_instance_success_rate"),
        ("final_unseen_category_success", "eval/unseen_category_success_rate"),
        ("env_steps_per_s", "charts/SPS"),
        ("updates_per_s", "charts/updates_per_second"),
        ("training_physics_errors", "charts/physics_errors"),  # None: a run from before the counter
    ):
        record[key] = last[tag][1] if tag in last else None
    record["env_steps"] = last["eval/train_success_rate"][0] if "eval/train_success_rate" in last else None
    record["eval_success"] = [[step, round(series[step], 4)] for step in sorted(series)]
    if series_tags:
        record["series"] = {tag: [[step, v[step]] for step in sorted(v)] for tag, v in extra.items()}
    return record


def hyperparameter_rows(hyperparameters: str) -> dict[str, str]:
    """{param: value} of the ``|param|value|`` table that an agent writes to TensorBoard at the
    start (and at every resume); a text that is not such a table is a ValueError."""
    rows = dict(line.strip("|").split("|", 1) for line in hyperparameters.splitlines() if line.count("|") == 3)
    if "param" not in rows:
        raise ValueError(f"hyperparameters: not an agent's |param|value| table: {hyperparameters[:200]!r}")
    return rows


def precision_of(hyperparameters: str) -> str:
    """'bf16' or 'fp32': the learner's precision, from the ``|param|value|`` table that an agent
    writes to TensorBoard at the start (and at every resume). A run's numerics depend on it: the
    same seed in the other precision is another run (docs/design.md, "bf16 only where the CPU has it").
    A table without a bf16 row is an agent without the option (``agents/diffsac.py``): float32."""
    rows = hyperparameter_rows(hyperparameters)
    if rows.get("bf16", "False") not in ("True", "False"):
        raise ValueError(f"hyperparameters: bf16 must be True or False, got {rows['bf16']!r}")
    return "bf16" if rows.get("bf16") == "True" else "fp32"


def first_step_at(series: list[list[float]], bar: float) -> int | None:
    """The first evaluation step whose success is >= bar (series: [[step, success], ...] in step
    order), or None if none is."""
    return next((int(step) for step, value in series if value >= bar - 1e-6), None)


def agent_summary(records: list[dict], bar: float) -> str:
    """Per agent and precision, over its seeds: the final success (mean +- std over finished
    seeds), the first evaluation step at >= bar and the peak (with its step) of each seed, and
    every seed's evaluation series. The README's prose on "when they get there" is read from this
    block."""
    lines = []
    for agent, precision in dict.fromkeys((r["agent"], r["precision"]) for r in records):
        runs = [r for r in records if (r["agent"], r["precision"]) == (agent, precision) and r.get("eval_success")]
        if not runs:
            continue
        done = [r["final_eval_success"] for r in runs if r["finished"]]
        final = f"{np.mean(done):.2f} +- {np.std(done):.2f} over {len(done)} finished" if done else "no seed finished"
        lines.append(f"{agent} ({precision}): final {final}")
        for r in runs:
            first = first_step_at(r["eval_success"], bar)
            peak_step, peak = max(r["eval_success"], key=lambda sv: (sv[1], -sv[0]))  # the earliest peak
            lines.append(
                f"  seed {r['seed']}{'' if r['finished'] else ' (running)'}:"
                f" first >= {bar:.2f} at {f'{first / 1000:.0f}k' if first is not None else '-'},"
                f" peak {peak:.2f} at {peak_step / 1000:.0f}k;"
                f" {' / '.join(f'{v:.2f}' for _, v in r['eval_success'])}"
            )
    return "\n".join(lines)


def markdown_table(records: list[dict]) -> str:
    """The README's table: one row per run (a run still going says how far it has got)."""
    unseen = any(r.get("final_unseen_instance_success") is not None for r in records)
    head = "| agent | seed | precision | env steps | final success (train) |"
    head += " unseen instance | unseen category |" if unseen else ""
    head += " final distance | wall time | env steps/s | updates/s |"
    rows = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in records:
        if r["env_steps"] is None:
            continue
        steps = f"{r['env_steps'] / 1000:.0f}k" + ("" if r["finished"] else " (running)")
        row = f"| {r['agent']} | {r['seed']} | {r['precision']} | {steps} | {r['final_eval_success']:.2f} |"
        if unseen:
            row += "".join(
                f" {r[k]:.2f} |" if r.get(k) is not None else " - |"
                for k in ("final_unseen_instance_success", "final_unseen_category_success")
            )
        row += (
            f" {100 * r['final_eval_distance_m']:.1f} cm | {r['wall_time_s'] / 3600:.2f} h |"
            f" {r['env_steps_per_s']:.1f} | {r['updates_per_s']:.1f} |"
        )
        rows.append(row)
    return "\n".join(rows)


def ledger_path(env_id: str) -> Path:
    """The committed record of the finished and running seeds of ``env_id`` (see the module doc)."""
    return ROOT / "docs" / "results" / f"learning_{env_id}.json"


def merge_records(kept: list[dict], found: list[dict]) -> list[dict]:
    """The ledger's records after a collection, sorted by agent (``HYBRID_AGENTS``'s order, others
    after them by name) and seed.

    kept: the ledger's records; found: those just read from runs/. A found record replaces the
    kept one of its (agent, seed, precision) (``run_key``), except that a seed restarted from
    scratch and still running does not erase a finished result (a finished found record always
    replaces: it is the newer run). A seed in the other precision is a record of its own, beside
    the first. Kept records whose runs are no longer on this machine stay as they are.
    """
    merged = {run_key(r): r for r in kept}
    for r in found:
        old = merged.get(run_key(r))
        if old is None or r["finished"] or not old["finished"]:
            merged[run_key(r)] = r
    rank = {a: i for i, a in enumerate(HYBRID_AGENTS)}
    return sorted(
        merged.values(), key=lambda r: (rank.get(r["agent"], len(rank)), r["agent"], r["precision"], r["seed"])
    )


def machine() -> str:
    """The machine a record was collected on: ``cpu_name()`` and the logical cores (the README's
    figures name it), e.g. 'AMD EPYC (family 25, model 17) x 2'."""
    import os

    return f"{cpu_name()} x {os.cpu_count()}"


def run_folder(env_id: str, agent: str, seed: int, runs_dir: Path | None = None) -> Path | None:
    """The newest ``runs/{env_id}__{agent}__{seed}__{time}`` folder (of ``runs_dir``, default the
    checkout's ``runs/``), or None. Of one seed in both precisions on one machine only the newer is
    read: collect (and evaluate) the first before the second is started."""
    runs_dir = ROOT / "runs" if runs_dir is None else Path(runs_dir)
    runs = sorted(runs_dir.glob(f"{env_id}__{agent}__{seed}__*"), key=lambda p: int(p.name.split("__")[-1]))
    return runs[-1] if runs else None


@dataclass(frozen=True)
class TrainJob:
    """One learning run, (agent, seed) on ``env_id``, as a job of ``benchmarks/launchers.py``:

        python agents/<agent>.py --preset P --seed S --env-id E --checkpoint-every C --save-model
            --eval-episodes K <extra> [--resume runs/<run>/checkpoint.pt]

    run in the folder above ``runs_dir`` (None: the checkout's ``runs/``; the agent writes
    ``runs/<run>`` under its working folder), its output
    appended to ``runs_dir/learning_<env_id>_<agent>_<seed>.log``. The command is built when the
    run starts (``command``), from the newest run folder of (env_id, agent, seed) (``run_folder``):
    finished (its ``<agent>.cleanrl_model`` exists): nothing to do; with a ``checkpoint.pt``:
    resumed from it; alive in another process (``launchers.live_processes``): not started twice.
    """

    agent: str
    seed: int
    env_id: str
    preset: str
    checkpoint_every: int
    eval_episodes: int
    extra: tuple[str, ...] = ()
    runs_dir: Path | None = None
    python: str = sys.executable

    @property
    def runs(self) -> Path:
        return ROOT / "runs" if self.runs_dir is None else Path(self.runs_dir)

    @property
    def name(self) -> str:
        return f"{self.env_id} {self.agent} seed {self.seed}"

    @property
    def cwd(self) -> Path:
        return self.runs.parent

    @property
    def log(self) -> Path:
        return self.runs / f"learning_{self.env_id}_{self.agent}_{self.seed}.log"

    @property
    def script(self) -> Path:
        return ROOT / "agents" / f"{self.agent}.py"

    def folder(self) -> Path | None:
        """The run's folder (the newest of its seed), or None before it started."""
        return run_folder(self.env_id, self.agent, self.seed, self.runs)

    def finished(self) -> bool:
        run = self.folder()
        return run is not None and (run / f"{self.agent}.cleanrl_model").is_file()

    def running(self) -> list[int]:
        """Pids of live processes of this run (same script, seed and task, in the same folder)."""
        flags = {"--seed": str(self.seed), "--env-id": self.env_id}
        return launchers.live_processes(self.script, flags, self.cwd)

    def base_command(self) -> list[str]:
        """The run's command without --resume: the same for the first start and every resume."""
        return [
            self.python,
            str(self.script),
            "--preset",
            self.preset,
            "--seed",
            str(self.seed),
            "--env-id",
            self.env_id,
            "--checkpoint-every",
            str(self.checkpoint_every),
            "--save-model",
            "--eval-episodes",
            str(self.eval_episodes),
            *self.extra,
        ]

    def command(self) -> list[str] | None:
        """The command that starts the run now, or continues it from its checkpoint; None when it has
        finished or is running in another process."""
        run = self.folder()
        if self.finished() or self.running():
            return None
        cmd = self.base_command()
        if run is not None and (run / "checkpoint.pt").is_file():
            cmd += ["--resume", str(run / "checkpoint.pt")]
        return cmd

    def skip_note(self) -> str:
        run = self.folder()
        if self.finished():
            return f"{run.name}: finished, skipped"
        pids = self.running()
        if pids:
            return f"{run.name if run else self.name}: running now (pid {', '.join(map(str, pids))}), not started again"
        return f"{self.name}: nothing to skip"


def train_jobs(
    agents: list[str],
    seeds: list[int],
    env_id: str,
    preset: str,
    checkpoint_every: int,
    extra: list[str] = (),
    eval_episodes_per_split: int | None = None,
    runs_dir: Path | None = None,
) -> list[TrainJob]:
    """The runs of agents x seeds, seed-major (every agent's seed 1 first), as ``main`` launches
    them; ``eval_episodes_per_split`` None: ``eval_episodes(env_id, extra)``."""
    episodes = eval_episodes(env_id, extra) if eval_episodes_per_split is None else eval_episodes_per_split
    return [
        TrainJob(agent, seed, env_id, preset, checkpoint_every, episodes, tuple(extra), runs_dir)
        for seed in seeds
        for agent in agents
    ]


def main():
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--agents", nargs="+", default=["hacman", "hysac"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--env-id", default="PoseAlignCubePlanar-v0")
    parser.add_argument("--preset", default="cpu")
    launchers.add_arguments(parser, "runs at once (each is one process on one core with --preset cpu)")
    parser.add_argument(
        "--checkpoint-every", type=int, default=5_000, help="env steps between resumable checkpoints"
    )
    parser.add_argument(
        "--collect",
        action="store_true",
        help="launch nothing: merge the runs in runs/ into the ledger, summarise and plot it",
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        help="where the plot goes (default runs/learning_<env_id>.png; the README's docs/ plots only when named)",
    )
    parser.add_argument("--random-baseline", action="store_true", help="only measure the random policy")
    parser.add_argument(
        "--bar", type=float, default=0.80, help="the success level whose first evaluation step is reported"
    )
    parser.add_argument("--episodes", type=int, default=100, help="episodes of the random policy")
    parser.add_argument("--num-points", type=int, default=200, help="points of the random policy's env")
    a = parser.parse_args(argv)
    launchers.check_arguments(parser, a)

    ledger = ledger_path(a.env_id)
    book = read_ledger(ledger, a.env_id)
    if a.random_baseline or "random_policy" not in book:
        rand = random_policy_success(a.env_id, a.num_points, a.episodes)
        book["random_policy"] = {"success": rand[0], "final_distance": rand[1], "episodes": a.episodes}
    rand = book["random_policy"]
    print(
        f"random policy on {a.env_id}: success {rand['success']:.2f}, "
        f"final distance {rand['final_distance']:.3f} m ({rand['episodes']} episodes)"
    )
    jobs = train_jobs(a.agents, a.seeds, a.env_id, a.preset, a.checkpoint_every, extra)
    if not (a.random_baseline or a.collect):
        # A run is finished when its final model exists; a killed one continues from its checkpoint.
        launchers.launch_from(a, jobs)
    found, here, today = [], machine(), datetime.date.today().isoformat()
    for job in jobs:
        run = job.folder()
        if run is None:
            continue
        record = {"agent": job.agent, "seed": job.seed, "finished": job.finished()}
        try:
            record.update(read_run(run))
        except ValueError as err:  # e.g. a run killed before it wrote anything: the others still count
            print(f"{run.name}: not collected: {err}", flush=True)
            continue
        record.update(machine=here, collected=today)
        found.append(record)
        print(json.dumps(record), flush=True)
    random = book["random_policy"]  # merged into the ledger as it is now, under its lock (another command
    # may have written it since): its runs with these in their place
    book = update_ledger(ledger, a.env_id, ROOT / "runs",
                         lambda current: {**current, "random_policy": random, "runs": merge_records(current["runs"], found)})  # fmt: skip
    print(f"{len(found)} runs read from runs/, {len(book['runs'])} in {ledger.relative_to(ROOT)}")
    print(markdown_table(book["runs"]))
    print(agent_summary(book["runs"], a.bar))
    # Not docs/ by default: the README's plots hold runs collected before the ledgers existed, and a
    # plain --collect once redrew one of them from the ledger alone.
    out = a.plot if a.plot is not None else ROOT / "runs" / f"learning_{a.env_id}.png"
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "plot_curves.py"),
            str(ledger),
            "--env-id",
            a.env_id,
            "--random",
            f"{rand['success']:.2f}",
            "--out",
            str(out),
            "--budget",
            f"preset {a.preset} {' '.join(extra)}".strip(),
        ],
        check=False,
    )


if __name__ == "__main__":
    from benchmarks.learning import main as main_  # the jobs' class by its module's name (Ray pickles it)

    main_()
