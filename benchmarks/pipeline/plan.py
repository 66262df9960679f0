"""The dry run of ``benchmarks/table1.py``: the real run's plan, printed, with an estimate of its time."""

from __future__ import annotations

from pathlib import Path

from benchmarks.pipeline.evaluations import (
    EVAL_MODES,
    LEDGER_ONLY_NOTE,
    duration,
    episode_seconds,
    plan_evaluations,
    training_hours,
)
from benchmarks.pipeline.protocol import REFERENCE_NAMES
from benchmarks.pipeline.references import cached_episodes, stale_note


def print_plan(a, jobs: list, elsewhere: list, to_train: list, kept: dict, book: dict, protocol: dict,
               protocol_path: Path, work: Path, here: str, refs: dict, ref_plan: dict) -> None:
    """The dry run: what the command would train, evaluate and run of the references, as the real run
    decides it (``plan_evaluations``, ``cached_episodes``), and an estimate of its time: training at the
    ledger's finished runs' median, an evaluation episode at the pusher's recorded episode time (the
    simulation dominates both), a reference's at its recorded ones, shared by ``--jobs``."""
    # the estimate: training from the ledger's finished runs of the agent, an evaluation episode at the
    # pusher's episode time (the simulation dominates both), a reference's at its recorded ones
    seconds, unknown = 0.0, []
    protocol_n = sum(len(v) for v in protocol.values())
    per_eval = episode_seconds(refs.get("scripted_pusher"))
    print("\ntraining (launcher %s):" % a.launcher)
    for job in jobs:
        if job in elsewhere:
            print(f"  {job.name}: {LEDGER_ONLY_NOTE}")
            continue
        cmd = job.command()
        print(f"  {job.name}: " + ("$ " + " ".join(cmd) if cmd else job.skip_note()))
        if cmd and not a.no_train:
            hours = training_hours(book, job.agent)
            if hours:
                seconds += 3600 * hours[len(hours) // 2] + (per_eval or 0.0) * protocol_n * len(EVAL_MODES)
                print(f"    about {hours[len(hours) // 2]:.1f} h (the ledger's finished runs of {job.agent}: "
                      f"{hours[0]:.1f}-{hours[-1]:.1f} h), then its evaluations")  # fmt: skip
            else:
                unknown.append(job.name)
        if cmd is None and not job.finished():
            print(f"    its command when it is started again: $ {' '.join(job.base_command())}"
                  + (f" --resume {job.folder() / 'checkpoint.pt'}" if job.folder() else ""))  # fmt: skip
    print("evaluations:")
    planned, evals = plan_evaluations(jobs, kept, protocol, protocol_path, work, here,
                                      again="learned" in a.reevaluate)
    for job in jobs:
        key = next((k for k in planned if k[:2] == (job.agent, job.seed)), None)
        if job in elsewhere:
            print(f"  {job.agent} seed {job.seed}: the ledger's evaluations (its model is not here)")
        elif key is None and job.finished():
            print(f"  {job.agent} seed {job.seed}: its folder holds no readable record, not evaluated")
        elif key is None or not planned[key]["finished"]:
            print(f"  {job.agent} seed {job.seed}: after its run finishes")
    for _, _, job, recorded in evals:
        print(f"  {job.name}: $ {' '.join(job.command())}" + ("  (again: compared with the ledger's)" if recorded else ""))
        if per_eval is None:
            unknown.append(job.name)
        seconds += (per_eval or 0.0) * protocol_n
    for kind, (config, wanted) in ref_plan.items():
        cached = {} if kind in a.reevaluate else cached_episodes(refs.get(kind), config)
        todo = sum((s, n, sd) not in cached for s, rows in wanted.items() for n, sd in rows)
        total = sum(len(v) for v in wanted.values())
        note = stale_note(refs.get(kind), config)
        print(f"{REFERENCE_NAMES[kind]}: {total} episodes, {total - todo} cached in the ledger, {todo} to run"
              + (" (again: compared with the ledger's)" if kind in a.reevaluate and refs.get(kind) else "")
              + (f" ({note})" if note and wanted else ""))  # fmt: skip
        if todo and episode_seconds(refs.get(kind)) is None:
            unknown.append(REFERENCE_NAMES[kind])
        seconds += todo * (episode_seconds(refs.get(kind)) or 0.0) / max(a.jobs, 1)
    parallel = min(a.jobs, max(len(to_train), 1))
    print(f"estimated time: about {duration(seconds / parallel)} with --jobs {a.jobs} "
          f"({duration(seconds)} of work)" if seconds else "estimated time: nothing to run", end="")
    print(f"; not estimated (no timed record in the ledger): {', '.join(unknown)}" if unknown else "")
    if elsewhere:
        print("the ledger holds rows that are not trained again: --ledger-dir DIR (a new folder) reproduces the "
              "table from scratch")  # fmt: skip
    print("dry run: nothing launched, nothing written")
