"""The learned rows: the runs to train (``benchmarks/learning.py``'s jobs at a budget), their records, and
the final-model evaluations on the protocol that the ledger does not hold yet (planned read-only, so that
the dry run prints the real plan), with the estimate of their time."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from benchmarks import launchers, learning
from benchmarks.common import ROOT
from benchmarks.pipeline.protocol import BUDGETS, ENV_ID, digest, file_digest
from benchmarks.pipeline.references import compare_episodes, split_episodes
from benchmarks.pipeline.summary import evaluation_of


@dataclass(frozen=True)
class EvalJob:
    """``python agents/<agent>.py --load-model M --eval-only --eval-protocol P --eval-out O``, in a
    scratch folder (the evaluation's TensorBoard folder would otherwise be the newest of its seed)."""

    agent: str
    seed: int
    model: Path
    protocol: Path
    out: Path
    log: Path
    python: str = sys.executable
    cwd: Path | None = None
    mode: str = "deterministic"  # the agents' --eval-mode

    @property
    def name(self) -> str:
        return f"evaluation {self.agent} seed {self.seed}" + ("" if self.mode == "deterministic" else f" ({self.mode})")

    def command(self) -> list[str]:
        return [self.python, str(ROOT / "agents" / f"{self.agent}.py"), "--load-model", str(self.model),
                "--eval-only", "--eval-protocol", str(self.protocol), "--eval-out", str(self.out),
                "--eval-mode", self.mode]  # fmt: skip

    def skip_note(self) -> str:
        return f"{self.name}: nothing to do"


EVAL_MODES = {"deterministic": "splits", "stochastic": "splits_stochastic"}
"""The agents' --eval-mode and the ledger field of its results: the table is the deterministic
policy's (the paper's Table 1 does not say which it used), the stochastic one, as the paper's
Fig. 2 executes it, is reported beside it."""


LEDGER_ONLY_NOTE = ("finished and evaluated in the ledger, its run folder is not here: not trained again (to "
                    "reproduce the table from scratch, give --ledger-dir a new folder)")  # fmt: skip


def training_jobs(budget: str, agents: list[str], seeds: list[int], extra: list[str] = (),
                  runs_dir: Path | None = None) -> list[learning.TrainJob]:
    """The learning runs of a budget: ``benchmarks/learning.py``'s jobs on ``PoseAlign6D-v0`` with the
    budget's preset, checkpoint interval and flags, then ``extra`` (the flags after --). ``cpu``'s are
    those of ``learning.py --env-id PoseAlign6D-v0 --checkpoint-every 2500``."""
    if budget not in BUDGETS:
        raise ValueError(f"budget: must be one of {tuple(BUDGETS)}, got {budget!r}")
    b = BUDGETS[budget]
    return learning.train_jobs(agents, seeds, ENV_ID, b.preset, b.checkpoint_every, [*b.flags, *extra],
                               b.run_eval_episodes, runs_dir)  # fmt: skip




def learned_record(job, here: str) -> dict | None:
    """A run's ledger record from its folder (``learning.read_run``): precision, env steps, wall time,
    evaluation series; None without a folder or without an agent's table yet."""
    run = job.folder()
    if run is None:
        return None
    try:
        record = learning.read_run(run)
    except ValueError as err:  # killed before it wrote anything
        print(f"{run.name}: not read: {err}", flush=True)
        return None
    return {"agent": job.agent, "seed": job.seed, "finished": job.finished(), **record, "machine": here}


def plan_evaluations(jobs, kept: dict, protocol: dict, protocol_path: Path, work: Path, here: str,
                     again: bool = False) -> tuple[dict, list[tuple]]:
    """(rows, evals) of the requested runs found in their folders. rows: {(agent, seed, precision):
    ledger record}, a finished run's with its final model's evaluations where the ledger holds them
    (the same model on the same protocol, reused unless ``again``), a running one's with its series
    only, unless the ledger holds a finished result of it (a restart does not erase it). evals:
    [(key, ledger slot, ``EvalJob``, the ledger's episodes of it or None)], the evaluations to run.
    Reads, writes nothing: the dry run prints this plan, ``evaluate_final_models`` carries it out."""
    sha = digest(protocol)
    rows, evals = {}, []
    for job in jobs:
        record = learned_record(job, here)
        if record is None:
            continue
        key = (job.agent, job.seed, record["precision"])
        old = kept.get(key, {})
        if not record["finished"]:
            if not old.get("splits"):
                rows[key] = record
            continue
        model = job.folder() / f"{job.agent}.cleanrl_model"
        record.update(model_sha256=file_digest(model), protocol_sha256=sha, evaluation_code=evaluation_code(job.agent))
        same = (old.get("model_sha256") == record["model_sha256"] and old.get("protocol_sha256") == sha
                and evaluation_of(old.get("evaluation_code")) == record["evaluation_code"])  # fmt: skip
        if old.get("splits") and not same and old.get("model_sha256") == record["model_sha256"]:
            print(f"{job.agent} seed {job.seed}: the ledger's evaluations of this model were made by "
                  f"{_made_by(old.get('evaluation_code'))}, not by this code: evaluated again")  # fmt: skip
        rows[key] = record
        for mode, slot in EVAL_MODES.items():  # the deterministic policy and the stochastic one
            recorded = old.get(slot) if same else None  # this model's episodes on this protocol
            if recorded and not again:
                print(f"{job.agent} seed {job.seed}: the {mode} evaluation of this model on this protocol is in "
                      "the ledger, reused")  # fmt: skip
                record[slot] = recorded
                continue
            out = work / f"eval_{job.agent}_{job.seed}_{mode}_{record['model_sha256']}.json"
            log = work / f"eval_{job.agent}_{job.seed}_{mode}.log"
            evals.append((key, slot, EvalJob(job.agent, job.seed, model, protocol_path, out, log, mode=mode), recorded))
    return rows, evals


def evaluation_code(agent: str) -> dict:
    """What makes a learned row's evaluation besides its model and protocol, part of its cache key:
    the package version, the digest of the code that runs it (nonprehensile_gym, nonprehensile_rl and
    the agent's file: ``code_digest``) and the rule of the policy's generator."""
    from benchmarks.common import code_digest, package_version
    from nonprehensile_rl.evaluation import POLICY_STREAMS

    return {"package_version": package_version(),
            "code_sha256": code_digest("nonprehensile_gym", "nonprehensile_rl", f"agents/{agent}.py"),
            "policy_streams": POLICY_STREAMS}  # fmt: skip


def _made_by(made: dict | None) -> str:
    made = evaluation_of(made)
    return (f"package {made['package_version'] or '(not recorded)'}, code {made['code_sha256'] or '(not recorded)'}, "
            f"policy streams {made['policy_streams'] or '(not recorded)'}")  # fmt: skip


def ledger_only(jobs: list, book: dict) -> list:
    """The jobs not to train: runs without a folder in ``--runs-dir`` whose (agent, seed) the ledger
    holds finished and evaluated (a result made elsewhere, that training anew would replace with
    another run of the same seed)."""
    done = {(r["agent"], r["seed"]) for r in book["runs"] if r.get("splits")}
    return [job for job in jobs if job.folder() is None and (job.agent, job.seed) in done]


def evaluate_final_models(a, jobs, kept: dict, protocol: dict, protocol_path: Path, work: Path, here: str,
                          again: bool = False) -> dict:
    """{(agent, seed, precision): ledger record} of the requested runs found in their folders
    (``plan_evaluations``), with the evaluations it plans run through the launcher; an episode
    evaluated again is compared with the ledger's (``compare_episodes``)."""
    rows, evals = plan_evaluations(jobs, kept, protocol, protocol_path, work, here, again)
    status = launchers.launch_from(a, [e for _, _, e, _ in evals], poll_s=1.0) if evals else {}
    for key, slot, job, recorded in evals:
        if status.get(job.name) != 0 or not job.out.is_file():
            print(f"{job.name}: failed (exit {status.get(job.name)}; log {job.log}): not in the table")
            rows[key]["eval_failed"] = True  # evaluated again by the next run
            continue
        results = json.loads(job.out.read_text())["results"]
        for split, res in results.items():
            if [list(x) for x in zip(res["objects"], res["seeds"])] != protocol[split]:
                raise SystemExit(f"{job.out}: its {split} episodes are not the protocol's")
            res["distance"] = [round(d, 5) for d in res["distance"]]
        if recorded:
            compare_episodes(job.name, split_episodes(recorded), split_episodes(results))
        rows[key][slot] = results
    return rows


def training_hours(book: dict, agent: str) -> list[float]:
    """The wall times (h) of the ledger's finished runs of ``agent``, shortest first."""
    return sorted(r["wall_time_s"] / 3600 for r in book["runs"]
                  if r["agent"] == agent and r.get("finished") and r.get("wall_time_s"))  # fmt: skip


def episode_seconds(row: dict | None) -> float | None:
    """The mean wall time (s) of a reference row's recorded episodes, or None where it has none."""
    times = [t for split in (row or {}).get("splits", {}).values() for t in split.get("wall_s") or [] if t is not None]
    return sum(times) / len(times) if times else None


def duration(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{max(seconds / 60, 1):.0f} min"
