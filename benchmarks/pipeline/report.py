"""Table 1 in markdown, from a ledger: printed by ``benchmarks/table1.py`` and rendered on the results
page."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from benchmarks.common import AGENT_NAMES, ROOT
from benchmarks.pipeline.protocol import BUDGETS, COLUMNS, ENV_ID


def _cell(s: dict | None) -> str:
    return "-" if s is None else f"{s['rate']:.2f} [{s['lo']:.2f}, {s['hi']:.2f}] ({s['k']}/{s['n']})"


def _frac(kn) -> str:
    k, n = kn
    return "-" if not n else f"{k / n:.2f} ({k}/{n})"


def _table(header: list[str], rows: list[list]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join("-" if v is None else str(v) for v in row) + " |" for row in rows]  # fmt: skip


def _seeds(row: dict) -> str:
    if row["kind"] != "learned":
        per = row.get("episodes_per_split", {})
        return "-" if len(set(per.values())) != 1 else f"({next(iter(per.values()))} ep./split)"
    return ", ".join(map(str, row["seeds"]))


def markdown(book: dict, level: str = "###") -> list[str]:
    """The report of a Table 1 ledger: the table in the paper's layout beside the paper's numbers, the
    budget statement, face change vs same face, per category, the failures. Every number is the
    ledger's ``summary``."""
    from nonprehensile_gym.geometry import GOAL_FACE_CHANGE_ANGLE
    from nonprehensile_gym.reward import SUCCESS_DISTANCE

    face_deg, success_cm = f"{np.degrees(GOAL_FACE_CHANGE_ANGLE):.0f} deg", f"{100 * SUCCESS_DISTANCE:.0f} cm"
    rows = book["summary"]["rows"]
    columns = [c for c in COLUMNS if any(c in r["splits"] for r in rows)]
    head = [c.replace("_", " ") for c in columns]
    out = [f"{level} Table 1 protocol, budget `{book['budget']}`: `{book['env_id']}`", "",
           f"Budget: {book['budget_text']}. Protocol: {book['protocol']['episodes_per_split']} episodes per split, "
           f"the same for every row (sha256 `{book['protocol']['sha256']}`: {book['protocol']['rule']}). "
           "Deterministic success with its Wilson 95 % interval over the row's episodes (successes/episodes); "
           "a row pools the seeds of one precision, checkpoint rule and package version (`package`: the package "
           f"version that evaluated it; this ledger was written by {book.get('package_version') or '(not recorded)'}). "
           f"Command: `{book['command']}`.", ""]  # fmt: skip
    body = []
    for r in rows:
        paper = r.get("paper") or {}
        body.append([r["label"], _seeds(r)] + [_cell(r["splits"].get(c)) for c in columns]
                    + [f"{paper[c][0]:.2f} +- {paper[c][1]:.2f}" if c in paper else None
                       for c in ("unseen_category", "unseen_instance")] + [_package(r, book)])  # fmt: skip
    out += _table(["method", "seeds"] + head + ["paper: unseen category", "paper: unseen instance", "package"], body)
    out += [""]
    rules = [r for r in rows if r.get("checkpoint_rule") == "reset"]
    if rules:
        out += [", ".join(r["label"] for r in rules) + ": trained under the older checkpoint rule ('reset': a "
                "checkpoint cut the running episodes, so the checkpoint interval is part of its numbers; the others "
                "'snapshot': the episodes were saved and continued). Seeds of the two rules are not pooled.", ""]
    out += _object_section(rows, columns, head, book["summary"].get("statistics", {}))
    out += _paired_section(book["summary"], level)
    stochastic = [r for r in rows if r.get("stochastic")]
    if stochastic:
        from nonprehensile_rl.evaluation import COUPLED_STREAMS

        coupled = [r["label"] for r in stochastic if _streams(r) == COUPLED_STREAMS]
        out += ["The same models' stochastic policy (`--eval-mode stochastic`: sampled location and motion, as "
                "they explore; HACMan's rule softmax(Q1 / T) with epsilon), on the same episodes:", ""]  # fmt: skip
        out += _table(["method", "seeds"] + head + ["policy streams"],
                      [[r["label"], _seeds(r)] + [_cell(r["stochastic"].get(c)) for c in columns]
                       + ["coupled" if r["label"] in coupled else _streams(r) and "independent" or "not recorded"]
                       for r in stochastic]) + [""]  # fmt: skip
        if coupled:
            out += [f"{', '.join(coupled)}: evaluated under the coupled streams ({COUPLED_STREAMS}), before each "
                    "policy got its own branch of the episode seed; their models are gone, so they stand as "
                    "evaluated. HACMan's epsilon draw there replayed the env's scale draw (every first-poke "
                    "exploration fell on a 0.8-scale episode); the SAC agents sample from torch's generator, which "
                    "the coupling did not touch, but their torch seed was the episode seed itself. The "
                    "deterministic rows draw nothing.", ""]  # fmt: skip
    if book["summary"].get("other_protocol"):
        out += ["Evaluated on another protocol, not in the table (run the command again with their seeds): "
                + ", ".join(book["summary"]["other_protocol"]) + ".", ""]  # fmt: skip
    several = [r for r in rows if len(r.get("per_seed", {})) > 1]
    if several:
        out += ["Per seed:", ""]
        body = [[r["label"], seed] + [_cell(cells.get(c)) for c in columns]
                for r in several for seed, cells in r["per_seed"].items()]  # fmt: skip
        out += _table(["method", "seed"] + head, body) + [""]
    planner = book.get("references", {}).get("oracle_planner")
    out += [f"The paper's columns are the paper's figures ({book['paper']['source']}): {book['paper']['budget']}; "
            f"ours are at the budget `{book['budget']}` ({book['budget_text']}), so the two are not the same "
            "experiment. The scripted pusher and the planner ran on the same episodes"
            + (f"; the planner on the first {', '.join(f'{n} {s}' for s, n in planner['episodes_run'].items())} "
               "episodes of the splits (every object in turn), with the simulator as its model"
               if planner else "") + ".", ""]  # fmt: skip
    out += [f"{level}# Goals that need a face change vs the same face", "",
            f"A goal needs a face change when the start's up direction is more than {face_deg} from the goal's in the "
            "object frame (`benchmarks/solvability.py`); success (successes/episodes):", ""]  # fmt: skip
    body = [[r["label"]] + [_frac(r["face"][c][k]) if c in r["face"] else None for c in columns
                            for k in ("change", "same")] for r in rows]  # fmt: skip
    out += _table(["method"] + [f"{h}: {k}" for h in head for k in ("face change", "same face")], body) + [""]
    out += [f"{level}# Success per category", "", "Seeds pooled: success (successes/episodes).", ""]
    cats = [(c, cat) for c in columns for cat in sorted({k for r in rows for k in r["categories"].get(c, {})})]
    body = [[cat, c.replace("_", " ")] + [_frac(r["categories"].get(c, {}).get(cat, [0, 0])) for r in rows]
            for c, cat in cats]  # fmt: skip
    out += _table(["category", "split"] + [r["label"] for r in rows], body) + [""]
    out += [f"{level}# How the final models fail", "",
            "Over the failed episodes of all splits: the final distance (cm: median [quartiles]), near misses "
            f"(final distance under twice the {success_cm} success distance), failures on goals that need a face change, "
            f"failures that ended on the goal's face (the final up direction within {face_deg} of the goal's: a miss in "
            "place or yaw, not in face), "
            "the share of all the row's pokes that were invalid (the pre-contact pose in collision or out of "
            "reach: the env ran no motion), and the episodes that a diverged simulation ended (the env's "
            "`physics_error`: a failure of the physics, not of the policy; left out of the distances). 'not "
            "recorded' where the row's records lack the count; 'k of m': of the m failures whose seeds' records "
            "hold their final face.", ""]  # fmt: skip
    body = []
    for r in rows:
        f = r["failures"]
        dist = "-" if f["median_cm"] is None else f"{f['median_cm']:.1f} [{f['p25_cm']:.1f}, {f['p75_cm']:.1f}]"
        share = "not recorded" if f["invalid_poke_share"] is None else f"{f['invalid_poke_share']:.2f}"
        diverged = "not recorded" if f.get("diverged") is None else f["diverged"]
        on_face = "not recorded" if f.get("on_goal_face") is None else f["on_goal_face"]
        if f.get("on_goal_face_of") is not None:  # a seed's older records lack the final face
            on_face = f"{on_face} of {f['on_goal_face_of']}"
        body.append([r["label"], f["n"], dist, f["near_miss"], f["needs_face_change"], on_face, share, diverged])
    out += _table(["method", "failures", "final distance (cm)", "near misses", "needed a face change",
                   "ended on the goal's face", "invalid pokes", "diverged"], body) + [""]  # fmt: skip
    learned = [r for r in book["runs"] if r.get("eval_success")]
    if learned:
        out += ["Learning runs: " + "; ".join(
            f"{AGENT_NAMES.get(r['agent'], r['agent'])} seed {r['seed']} ({r['precision']}): "
            f"{'finished' if r.get('finished') else 'running'} at {_steps(r.get('env_steps'))} env steps"
            + (f", {r['wall_time_s'] / 3600:.2f} h" if r.get("wall_time_s") else "")
            + f", `{r.get('machine', 'not recorded')}`" for r in learned)
            + ".", ""]  # fmt: skip
    return out


def _package(row: dict, book: dict) -> str:
    made = row.get("evaluation") or {}
    if isinstance(made, list):
        return "several"
    version = made.get("package_version") or "not recorded"
    other = made.get("package_version") != book.get("package_version")
    stale = made.get("code_sha256") and book.get("code_sha256") and row["kind"] != "learned" and (
        made["code_sha256"] != book["code_sha256"])  # fmt: skip
    return version + (" (another version: not compared)" if other else "") + (" (older code)" if stale else "")


def _streams(row: dict) -> str | None:
    made = row.get("evaluation") or {}
    return None if isinstance(made, list) else made.get("policy_streams")


def _bootstrap_cell(s: dict | None) -> str:
    if s is None or s.get("object_lo") is None:
        return "-"
    return f"{s['rate']:.2f} [{s['object_lo']:.2f}, {s['object_hi']:.2f}] ({s['objects']} objects)"


def _object_section(rows: list[dict], columns: list[str], head: list[str], statistics: dict) -> list[str]:
    boot = statistics.get("bootstrap")
    if not boot:
        return []
    out = ["Where the uncertainty is: a split's episodes come from a few objects (unseen category: 5, unseen "
           "instance: 7) and most rows from one training seed, so the Wilson interval above, which takes every "
           "episode for an independent trial, is the interval of these objects and this seed only. Below, the same "
           "success with a bootstrap interval over objects: each replicate draws the split's objects with "
           "replacement and, within each object drawn, the row's seeds with replacement (rliable's stratified "
           "bootstrap with the objects as its tasks, resampled too), "
           f"{boot['replicates']:,} replicates, percentile {100 * boot['confidence']:.0f} % interval, the same object "
           "draws for every row (seeded). It is the interval of a claim about new objects of the split; with 5 "
           "objects it is itself coarse, and a row of one seed still says nothing of another seed.", ""]  # fmt: skip
    body = [[r["label"], _seeds(r)] + [_bootstrap_cell(r["splits"].get(c)) for c in columns] for r in rows]
    return out + _table(["method", "seeds"] + [f"{h}: over objects" for h in head], body) + [""]


def _p(x: float) -> str:
    return "< 0.0001" if x < 1e-4 else f"{x:.4f}"


def _paired_section(summary: dict, level: str) -> list[str]:
    tests = summary.get("paired")
    if not tests:
        return []
    stats = summary.get("statistics", {})
    out = [f"{level}# Paired comparisons", "",
           "Every row ran the same episodes, so two rows are compared episode by episode, not by whether their "
           "intervals overlap: the difference in success (first minus second) with its 95 % score interval for "
           "paired proportions (Newcombe's method 10), the episodes only one of the two solved, and the exact "
           "McNemar test (two-sided binomial test of those discordant episodes). The family is the "
           f"{stats.get('comparisons', len(tests))} comparisons of this table (per split, each learned evaluation "
           "against the scripted pusher and each pair of learned evaluations; a row of several seeds is compared "
           "seed by seed); Holm's step-down adjustment keeps the chance of any false claim among them under 5 % "
           "whatever their dependence: a difference is claimed where the Holm p is under 0.05 (in bold). Not "
           "adjusted for the object-level uncertainty above: a paired test says the two policies differ on these "
           "episodes, of these objects.", ""]  # fmt: skip
    if stats.get("left_out_of_comparisons"):
        out += ["Left out (another package version than the table's, another simulation of the episodes): "
                + ", ".join(stats["left_out_of_comparisons"]) + ".", ""]
    body = []
    for t in tests:
        holm = _p(t["p_holm"])
        body.append([t["split"].replace("_", " "), t["first"], t["second"],
                     f"{(t['both'] + t['first_only']) / t['n']:.3f} / {(t['both'] + t['second_only']) / t['n']:.3f}",
                     f"{t['first_only']} / {t['second_only']}", f"{t['diff']:+.3f} [{t['lo']:+.3f}, {t['hi']:+.3f}]",
                     _p(t["p"]), f"**{holm}**" if t["p_holm"] < 0.05 else holm])  # fmt: skip
    return out + _table(["split", "first", "second", "success", "only first / only second", "difference [95 %]",
                         "McNemar p", "Holm p"], body) + [""]  # fmt: skip


def _steps(n) -> str:
    return "-" if n is None else f"{n / 1000:.0f}k" if n >= 1000 else str(n)


def plot_curves(book: dict, ledger: Path, plot: Path, budget: str) -> None:
    """The learning curves of a ledger's runs (``scripts/plot_curves.py``) to ``plot``, the pusher's
    train success drawn as a line; nothing without a series."""
    if not any(r.get("eval_success") for r in book["runs"]):
        return
    import subprocess

    pusher = next((r for r in book["summary"]["rows"] if r["method"] == "scripted_pusher"), None)
    cmd = [sys.executable, str(ROOT / "scripts" / "plot_curves.py"), str(ledger), "--env-id", ENV_ID,
           "--out", str(plot), "--budget",
           f"budget {budget}: {BUDGETS[budget].label}; scripted pusher: the protocol's train episodes"]  # fmt: skip
    if pusher and "train" in pusher["splits"]:
        cmd += ["--scripted", f"{pusher['splits']['train']['rate']:.2f}"]
    subprocess.run(cmd, check=False)
