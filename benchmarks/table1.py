"""The paper's Table 1, end to end: train, evaluate on one fixed protocol, tabulate beside the paper.

    # the CPU budget, two agents, one seed (run it again after a kill: finished runs are skipped,
    # killed ones resume from their checkpoint, cached evaluations are not redone)
    python benchmarks/table1.py --budget cpu --agents hacman hysac --seeds 1
    # what it would run, launching nothing and writing nothing
    python benchmarks/table1.py --budget cpu --agents hacman hysac --seeds 1 --dry-run
    # the paper's setting on a GPU machine, as Ray tasks with one GPU each
    python benchmarks/table1.py --budget paper --seeds 1 2 3 --launcher ray --gpus-per-run 1
    # a cheaper planner row: its first 20 episodes per split (cached in the ledger, so a later
    # run with more only adds the missing ones)
    python benchmarks/table1.py --budget cpu --planner-episodes 20
    # evaluate the finished models and the pusher again (not the runs) and say whether every
    # episode repeats the ledger's, e.g. on another machine
    python benchmarks/table1.py --budget cpu --agents hacman --seeds 1 --no-train --reevaluate learned scripted_pusher

The protocol, step by step:

1. Training. Every (agent, seed) learns ``PoseAlign6D-v0`` (the 32 train objects of procedural44,
   6D goals) as ``benchmarks/learning.py`` runs it, through the same jobs (``learning.TrainJob``):
   ``python agents/<agent>.py --preset P --seed S --env-id PoseAlign6D-v0 --checkpoint-every C
   --save-model --eval-episodes 32 <flags after -->``, into ``--runs-dir``
   (``runs/PoseAlign6D-v0__<agent>__<seed>__<time>``, the newest folder of the seed). A run whose
   final model exists is skipped, a killed one resumes from its checkpoint, one alive in another
   process is left to it. A run that the ledger holds finished and evaluated, whose folder is not
   in ``--runs-dir`` (another machine's), is not trained again: remove its ledger record to train
   it anew. ``--budget cpu`` is exactly ``learning.py --env-id PoseAlign6D-v0
   --checkpoint-every 2500`` (preset cpu), so either command continues the other's runs.
2. The episodes. One protocol for every row: ``--episodes`` (200) per split of unseen_category,
   unseen_instance and train; episode i of a split is its object k = i mod (objects in the split)
   (the split's objects in turn), repeat r = i div (objects), reset seed
   ``np.random.SeedSequence([split index, k, r]).generate_state(1)[0]`` (split index in
   train, unseen_instance, unseen_category: 0, 1, 2), reset as ``env.reset(seed=seed,
   options={"object": name})`` of ``PoseAlign6D-v0`` with that split. A shorter protocol is a
   prefix of a longer one. It is written once to ``<runs-dir>/table1_<budget>/protocol_<n>.json``.
3. Evaluation. Each final model, deterministic, by the agent itself: ``python agents/<agent>.py
   --load-model M --eval-only --eval-protocol P --eval-out O`` (through the launcher, in a
   scratch folder); every episode's success, final distance, final tilt to the goal's up direction
   and ``physics_error`` (the env's message when a diverged simulation ended it, else "") go to the
   ledger.
4. References on the same episodes, in this process (or ``--jobs`` worker processes): the scripted
   planar pusher (``nonprehensile_gym.policies.planar_push_policy``, its tie-breaking generator
   from the episode seed's policy branch, ``nonprehensile_rl.evaluation.policy_streams``, never the
   env's stream) and the privileged oracle search planner (``OracleSearchPolicy``, seeded from the
   same branch; it simulates candidate pokes on the true state: an upper reference, not a
   baseline). The planner's default search costs a few
   seconds for an episode it solves in a few pokes and up to about a minute for one it does not
   (up to 1,920 simulated pokes at 10-25 ms on one core), hours for 600 episodes:
   ``--planner-episodes N`` runs the first N of each split (a balanced prefix: every object in
   turn), and its episodes are cached in the ledger, so a rerun (with more) does not redo them.
   A cached row (a reference's episodes, a learned model's evaluation) is reused only under the
   package version, code digest and policy-stream rule that made it (``reference_code``,
   ``evaluation_code``); otherwise it is run again, or, for a model that is gone, kept labelled
   with its package version and left out of the comparisons.
5. The ledger ``<ledger-dir>/table1_<budget>.json`` (``docs/results/`` by default; the smoke budget
   writes under ``--runs-dir`` unless given): per row and split every episode's object, seed,
   success, final distance (m) and final tilt to the goal's up direction (deg), with the pokes,
   invalid pokes and ``physics_error``; per protocol episode its category and whether its goal needs
   a face change (the start's up direction more than 45 deg from the goal's in the object frame,
   ``benchmarks/solvability.py``'s definition); the learning curves' series; and the summary
   that is printed and shown on the results page (``scripts/results_page.py``).
6. The report: success per split with Wilson 95 % intervals in the paper's layout (methods by
   unseen category, unseen instance, train), seeds pooled under one precision, checkpoint rule
   and package version, and with bootstrap intervals over objects (and seeds); paired
   comparisons of the rows on their shared episodes (difference with Newcombe's interval, exact
   McNemar, Holm over the table's comparisons, ``benchmarks/intervals.py``); the paper's numbers beside ours,
   labelled with the paper's budget (200 runs, 200k env steps, PointNet++ on a GPU); success on
   goals that need a face change vs the same face; success per category; the failures (final
   distance of the failed episodes, near misses within twice the success distance, those that
   ended on the goal's face, the share of invalid pokes and the episodes a diverged simulation
   ended, where recorded); and the learning
   curves (success vs env steps, mean and spread over seeds, ``scripts/plot_curves.py``) to ``--plot``.

A run or an evaluation that failed (with Ray: after its retries) is left out of the table, named,
and makes the command exit with status 1 after the ledger of the others is written; running the
command again continues it. Several commands may run at once (e.g. one per agent): each merges its
rows into the ledger as it is when it writes (under a lock), so none loses another's.

Budgets (``--budget``): ``cpu``: ``--preset cpu`` (tiny PointNet, 200 + 200 points, 0.5 updates
per env step, 50k env steps, checkpoints every 2500); ``paper``: ``--preset paper`` (PointNet++,
400 + 400 points, 2 updates per env step, 200k env steps: a GPU); ``smoke``: a test of the
machinery (160 env steps, 32 points, the tiny net, 2 episodes per split).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from benchmarks import launchers, learning
from benchmarks.common import HYBRID_AGENTS, ROOT, read_ledger, run_key
from benchmarks.pipeline.evaluations import (
    LEDGER_ONLY_NOTE,
    evaluate_final_models,
    ledger_only,
    training_jobs,
)
from benchmarks.pipeline.ledger import ledger_file, merge_into, update_ledger
from benchmarks.pipeline.plan import print_plan
from benchmarks.pipeline.protocol import (
    BUDGETS,
    ENV_ID,
    PAPER,
    PROTOCOL_RULE,
    REFERENCES,
    SPLITS,
    digest,
    object_set_of,
    protocol_episodes,
)
from benchmarks.pipeline.references import reference_code, reference_row
from benchmarks.pipeline.report import markdown, plot_curves


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget", default="cpu", choices=list(BUDGETS), help="what the runs learn with (above)")
    parser.add_argument("--agents", nargs="+", default=list(HYBRID_AGENTS), choices=HYBRID_AGENTS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    launchers.add_arguments(parser, "runs (and evaluations) at once; the references' worker processes")
    parser.add_argument("--episodes", type=int, default=None, help="protocol episodes per split (default: the budget's, 200)")
    parser.add_argument("--planner-episodes", type=int, default=None,
                        help="the planner's episodes per split, the first of the protocol (default: the budget's; "
                             "all but for smoke); 0: no planner row")  # fmt: skip
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs",
                        help="the runs folder, named runs (the agents write runs/<run> under its parent); default runs/")
    parser.add_argument("--ledger-dir", type=Path, default=None,
                        help="where table1_<budget>.json goes (default docs/results/; smoke: <runs-dir>/table1_smoke/)")
    parser.add_argument("--plot", type=Path, default=None,
                        help="the learning curves (default: table1_<budget>.png beside the ledger folder)")
    parser.add_argument("--no-train", action="store_true", help="launch no training: evaluate what has finished")
    parser.add_argument("--reevaluate", nargs="+", default=[], choices=["learned", *REFERENCES],
                        help="evaluate these rows again although the ledger holds their episodes (the requested "
                             "agents' final models, the pusher, the planner), and say whether each episode "
                             "repeats the ledger's")  # fmt: skip
    parser.add_argument("--dry-run", action="store_true", help="print what would run; launch and write nothing")
    a = parser.parse_args(argv)
    launchers.check_arguments(parser, a)
    budget = BUDGETS[a.budget]
    episodes = budget.episodes if a.episodes is None else a.episodes
    if episodes < 1:
        parser.error(f"--episodes must be >= 1, got {episodes}")
    planner_n = budget.planner_episodes if a.planner_episodes is None else a.planner_episodes
    if planner_n is not None and planner_n < 0:
        parser.error(f"--planner-episodes must be >= 0, got {planner_n}")
    planner_n = episodes if planner_n is None else min(planner_n, episodes)
    runs_dir = a.runs_dir.resolve()
    if runs_dir.name != "runs":
        parser.error(f"--runs-dir must be a folder named runs (the agents write runs/<run> under their working "
                     f"folder, its parent), got {a.runs_dir}")  # fmt: skip
    ledger_dir = a.ledger_dir or (runs_dir / f"table1_{a.budget}" if budget.ledger_in_runs else ROOT / "docs" / "results")
    ledger = ledger_file(ledger_dir, a.budget)
    plot = a.plot or Path(ledger_dir).resolve().parent / f"table1_{a.budget}.png"
    work = runs_dir / f"table1_{a.budget}"

    from nonprehensile_gym.objects import load_object_set
    from nonprehensile_gym.policies import OracleSearchPolicy

    object_set = object_set_of(extra)
    objects = load_object_set(object_set)
    protocol = protocol_episodes({s: objects.names(s) for s in SPLITS}, episodes)
    protocol_sha = digest(protocol)
    protocol_path = work / f"protocol_{episodes}.json"
    jobs = training_jobs(a.budget, a.agents, a.seeds, extra, runs_dir)
    book = read_ledger(ledger, ENV_ID)
    kept = {run_key(r): r for r in book["runs"]}
    here = learning.machine()
    elsewhere = ledger_only(jobs, book)
    to_train = [job for job in jobs if job not in elsewhere]
    planner = OracleSearchPolicy(**budget.planner)  # the planner's arguments as it resolves them (k_max)
    planner_config = {k: getattr(planner, k) for k in ("k", "k_max", "gap_share", "beam", "k2", "tilt_weight", "mix",
                                                       "overshoot")}
    env_config = {"env_id": ENV_ID, "object_set": object_set, "num_points": budget.num_points,
                  "camera_resolution": budget.camera_resolution, **reference_code()}  # fmt: skip
    refs = book.get("references", {})
    ref_plan = {
        "scripted_pusher": ({**env_config, "protocol_sha256": protocol_sha}, protocol),
        "oracle_planner": ({**env_config, "planner": planner_config},
                           {s: rows[:planner_n] for s, rows in protocol.items()} if planner_n else {}),
    }
    command = "python benchmarks/table1.py " + " ".join(argv + (["--", *extra] if extra else []))

    print(f"Table 1 protocol, budget {a.budget}: {budget.text}")
    print(f"protocol: {episodes} episodes per split ({', '.join(f'{s} {len(objects.names(s))} objects' for s in protocol)}),"
          f" sha256 {protocol_sha}, file {protocol_path}; ledger {ledger}")  # fmt: skip

    if a.dry_run:
        print_plan(a, jobs, elsewhere, to_train, kept, book, protocol, protocol_path, work, here, refs, ref_plan)
        return

    # the protocol, written once
    work.mkdir(parents=True, exist_ok=True)
    if not protocol_path.is_file():
        protocol_path.write_text(json.dumps({"rule": PROTOCOL_RULE, "object_set": object_set, "sha256": protocol_sha,
                                             "episodes": protocol}))  # fmt: skip
    elif json.loads(protocol_path.read_text())["episodes"] != protocol:
        raise SystemExit(f"{protocol_path}: holds other episodes than this protocol's; remove it")

    with launchers.session(a):  # one Ray (with --launcher ray) for the training and the evaluations
        # training (finished runs skipped, killed ones resumed)
        for job in elsewhere:
            print(f"{job.name}: {LEDGER_ONLY_NOTE}", flush=True)
        trained = {} if a.no_train else launchers.launch_from(a, to_train, poll_s=2.0 if a.budget == "smoke" else 5.0)
        # the final models on the protocol
        rows = evaluate_final_models(a, jobs, kept, protocol, protocol_path, work, here,
                                     again="learned" in a.reevaluate)
    # the references on the same episodes
    info = {}
    for kind, (config, wanted) in ref_plan.items():
        refs[kind], found = reference_row(kind, config, wanted, refs.get(kind), planner_config, a.jobs,
                                          again=kind in a.reevaluate)
        if kind == "scripted_pusher":
            info = found
        if refs[kind] is None:
            del refs[kind]

    header = {"env_id": ENV_ID, "kind": "table1", "budget": a.budget, "budget_text": budget.text, "command": command,
              "machine": here, **{k: env_config[k] for k in ("package_version", "code_sha256")}, "protocol": {"episodes_per_split": episodes, "sha256": protocol_sha,
                                            "rule": PROTOCOL_RULE, "object_set": object_set},
              "paper": PAPER}  # fmt: skip
    # merged into the ledger as it is now: another command may have written its rows since this one read it
    book = update_ledger(ledger, ENV_ID, work, lambda current: merge_into(current, header, rows, refs, protocol, info))
    print(f"wrote {ledger}\n")
    print("\n".join(markdown(book)))
    plot_curves(book, ledger, plot, a.budget)
    failed = [name for name, code in trained.items() if code != 0]
    failed += [f"evaluation {agent} seed {seed}" for (agent, seed, _), r in rows.items() if r.get("eval_failed")]
    if failed:  # the table holds the others; a rerun continues the failed runs from their checkpoints
        raise SystemExit(f"failed: {', '.join(failed)} (logs in {runs_dir} and {work})")


if __name__ == "__main__":
    from benchmarks.table1 import main as main_  # the jobs' classes by their module's name (Ray pickles them)

    main_()
