"""What Table 1's rows say: success per split with intervals (Wilson, the object-level bootstrap), seeds
pooled only under one precision, checkpoint rule and package version, and the paired comparisons under
Holm (``benchmarks.intervals``)."""

from __future__ import annotations

import numpy as np

from benchmarks.common import AGENT_NAMES, HYBRID_AGENTS
from benchmarks.pipeline.protocol import COLUMNS, REFERENCE_NAMES, REFERENCES, SPLITS


def _rate(success: list[float]) -> dict:
    from benchmarks.final_eval import wilson_interval

    k, n = round(sum(success)), len(success)
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "rate": round(k / n, 4), "lo": round(lo, 4), "hi": round(hi, 4)}


def summarise_row(label: str, method: str, kind: str, splits: list[dict], episodes: dict, seeds: list) -> dict:
    """The summary of one table row from its seeds' splits ({split: {"objects", "seeds", "success",
    "distance", ...}} each; episodes: the ledger's protocol table, {split: [[object, seed, category,
    needs face change, start tilt], ...]}). Success with its Wilson 95 % interval per split, on
    face-change goals and same-face goals, per category; the failed episodes' final distance
    (cm: quartiles), near misses (< twice the success distance), those left on the goal's face
    (final up direction within ``GOAL_FACE_CHANGE_ANGLE`` of the goal's: a miss in place or yaw, not
    in face), invalid pokes and diverged simulations (where recorded; a diverged episode's distance,
    read from the broken state, is left out of the distances, the split's mean final distance
    included)."""
    from nonprehensile_gym.geometry import GOAL_FACE_CHANGE_ANGLE
    from nonprehensile_gym.reward import SUCCESS_DISTANCE

    row = {"label": label, "method": method, "kind": kind, "seeds": seeds, "splits": {}, "face": {},
           "categories": {}}  # fmt: skip
    failures, invalid, pokes, diverged = [], 0, 0, 0
    near = need = on_face = face_known = 0
    for split in COLUMNS:
        parts = [s[split] for s in splits if split in s]
        if not parts:
            continue
        info = {(name, seed): (cat, face) for name, seed, cat, face, _ in episodes[split]}
        success = [x for p in parts for x in p["success"]]
        distance = [x for p in parts for x in p["distance"]]
        keys = [(name, seed) for p in parts for name, seed in zip(p["objects"], p["seeds"])]
        errors = [e for p in parts for e in p.get("physics_error") or [None] * len(p["success"])]
        kept = [d for d, error in zip(distance, errors) if not error]  # a diverged state's distance is no distance
        row["splits"][split] = {**_rate(success), "distance_cm": round(100 * float(np.mean(kept)), 2) if kept else None,
                                "diverged": sum(bool(e) for e in errors)}  # fmt: skip
        change = [ok for ok, key in zip(success, keys) if info[key][1]]
        same = [ok for ok, key in zip(success, keys) if not info[key][1]]
        row["face"][split] = {"change": [round(sum(change)), len(change)], "same": [round(sum(same)), len(same)]}
        cats: dict[str, list] = {}
        for ok, key in zip(success, keys):
            cats.setdefault(info[key][0], []).append(ok)
        row["categories"][split] = {c: [round(sum(v)), len(v)] for c, v in sorted(cats.items())}
        tilts = [t for p in parts for t in p.get("final_tilt_deg") or [None] * len(p["success"])]
        for ok, d, key, error, tilt in zip(success, distance, keys, errors, tilts):
            if error:
                diverged += 1
            elif not ok:
                failures.append(d)
                near += d < 2 * SUCCESS_DISTANCE
                on_face += tilt is not None and tilt <= np.degrees(GOAL_FACE_CHANGE_ANGLE)
                face_known += tilt is not None
            need += not ok and info[key][1]
        if all("invalid_pokes" in p for p in parts):
            invalid += sum(x for p in parts for x in p["invalid_pokes"])
            pokes += sum(x for p in parts for x in p["pokes"])
    recorded = all("invalid_pokes" in s[split] for s in splits for split in s)
    errors_recorded = all(e is not None for s in splits for split in s for e in s[split].get("physics_error") or [None])
    q = np.percentile(failures, [25, 50, 75]) if failures else [None] * 3
    row["failures"] = {"n": len(failures) + diverged, "p25_cm": _cm(q[0]), "median_cm": _cm(q[1]),
                       "p75_cm": _cm(q[2]), "near_miss": int(near), "needs_face_change": int(need),
                       "invalid_poke_share": round(invalid / pokes, 4) if recorded and pokes else None,
                       "diverged": diverged if errors_recorded else None,
                       "on_goal_face": int(on_face) if face_known else None,
                       "on_goal_face_of": int(face_known) if 0 < face_known < len(failures) else None}  # fmt: skip
    return row


def _cm(x):
    return None if x is None else round(100 * float(x), 2)


BOOTSTRAP = {"replicates": 10_000, "seed": 0, "confidence": 0.95}
"""The object-level bootstrap (``benchmarks.intervals.object_bootstrap``): split i's draws come from
``SeedSequence([seed, i])``, the same objects drawn for every row of the split."""


EVALUATION_FIELDS = ("package_version", "code_sha256", "policy_streams")
"""What made an evaluation besides its model and protocol: the package version (the physics), the
code's digest and the rule of the policy's generator; part of every cache key."""


def evaluation_of(made: dict | None) -> dict:
    """{field: value or None} of ``EVALUATION_FIELDS`` in a learned record's ``evaluation_code`` or a
    reference row's ``config``."""
    return {f: (made or {}).get(f) for f in EVALUATION_FIELDS}


def summarise(book: dict) -> dict:
    """{"rows": [...], "paired": [...], "statistics": {...}, "other_protocol": [...]}. rows: the learned
    rows pooled over the seeds of one (agent, precision, checkpoint rule, package version), in the
    paper's order, then the references, each as ``summarise_row`` with per split its object-level
    bootstrap interval (``object_lo``, ``object_hi``) and what evaluated it (``evaluation``); rows
    evaluated on another protocol than the ledger's (another --episodes) are named, not pooled.
    paired: ``paired_comparisons``."""
    from benchmarks.intervals import object_bootstrap

    rows, units = [], []
    sha = book["protocol"]["sha256"]
    learned = [r for r in book["runs"] if r.get("splits") and r.get("protocol_sha256") == sha]
    other = [f"{r['agent']} seed {r['seed']} ({r['precision']})" for r in book["runs"]
             if r.get("splits") and r.get("protocol_sha256") != sha]  # fmt: skip
    groups: dict[tuple, list] = {}
    for r in learned:  # seeds pool only under the same precision, checkpoint rule and package version
        made = evaluation_of(r.get("evaluation_code"))
        groups.setdefault((r["agent"], r["precision"], r.get("checkpoint_rule"), made["package_version"]), []).append(r)
    kinds: dict[str, list] = {}
    for key in groups:
        kinds.setdefault(key[0], []).append(key)
    rank = {a: i for i, a in enumerate(HYBRID_AGENTS)}

    def bootstrap(row: dict, per_seed: list[dict]) -> None:
        for split in row["splits"]:
            parts = [p[split] for p in per_seed if split in p]
            objects = parts[0]["objects"]
            index = {(n, sd): i for i, (n, sd) in enumerate(zip(objects, parts[0]["seeds"]))}
            wins = np.zeros((len(parts), len(objects)))
            for j, p in enumerate(parts):
                for name, seed, ok in zip(p["objects"], p["seeds"], p["success"]):
                    wins[j, index[(name, seed)]] = ok
            rng = np.random.default_rng(np.random.SeedSequence([BOOTSTRAP["seed"], SPLITS.index(split)]))
            lo, hi = object_bootstrap(wins, objects, rng, BOOTSTRAP["replicates"], BOOTSTRAP["confidence"])
            row["splits"][split].update(object_lo=round(lo, 4), object_hi=round(hi, 4), objects=len(set(objects)))

    for key, group in sorted(groups.items(), key=lambda kv: (rank.get(kv[0][0], 99), [str(x) for x in kv[0]])):
        agent, precision, rule, version = key
        group = sorted(group, key=lambda r: r["seed"])
        keys = kinds[agent]  # the agent's rows: each says what sets it apart from the others
        texts = (precision, f"{rule} checkpoints", f"package {version}")
        label = AGENT_NAMES.get(agent, agent) + "".join(
            f" ({text})" for i, text in enumerate(texts) if len({k[i + 1] for k in keys}) > 1)
        seeds = [r["seed"] for r in group]
        row = summarise_row(label, agent, "learned", [r["splits"] for r in group], book["episodes"], seeds)
        made = [evaluation_of(r.get("evaluation_code")) for r in group]
        row.update(precision=precision, checkpoint_rule=rule,
                   env_steps=sorted({r.get("env_steps") for r in group}, key=str),
                   paper=book["paper"]["rows"].get(agent),
                   evaluation=made[0] if len({str(m) for m in made}) == 1 else made,
                   per_seed={str(r["seed"]): {c: _rate(r["splits"][c]["success"]) for c in COLUMNS if c in r["splits"]}
                             for r in group})  # fmt: skip
        bootstrap(row, [r["splits"] for r in group])
        if all(r.get("splits_stochastic") for r in group):
            row["stochastic"] = {c: _rate([x for r in group for x in r["splits_stochastic"][c]["success"]])
                                 for c in COLUMNS if all(c in r["splits_stochastic"] for r in group)}  # fmt: skip
        rows.append(row)
        for r in group:  # the paired tests compare single evaluations: one model on the protocol's episodes
            units.append({"label": label if len(group) == 1 else f"{label} seed {r['seed']}", "method": agent,
                          "package_version": version, "splits": r["splits"]})  # fmt: skip
    for kind in REFERENCES:
        ref = book.get("references", {}).get(kind)
        if ref and ref.get("splits"):
            row = summarise_row(REFERENCE_NAMES[kind], kind, kind, [ref["splits"]], book["episodes"], [])
            row["episodes_per_split"] = {s: len(v["success"]) for s, v in ref["splits"].items()}
            row["evaluation"] = evaluation_of(ref.get("config"))
            bootstrap(row, [ref["splits"]])
            rows.append(row)
            if kind == "scripted_pusher":
                units.append({"label": row["label"], "method": kind, "splits": ref["splits"],
                              "package_version": row["evaluation"]["package_version"]})  # fmt: skip
    paired, left_out = paired_comparisons(units, book.get("package_version"))
    statistics = {"bootstrap": BOOTSTRAP, "comparisons": len(paired), "multiplicity": "holm",
                  "left_out_of_comparisons": left_out}  # fmt: skip
    return {"rows": rows, "paired": paired, "statistics": statistics, "other_protocol": other}


def _sig(p: float) -> float:
    return float(f"{p:.3g}")


def paired_comparisons(units: list[dict], version: str | None) -> tuple[list[dict], list[str]]:
    """The paired tests of a table: per split (in ``COLUMNS`` order), each learned evaluation against
    the scripted pusher, then each pair of learned evaluations, on the episodes both ran (matched by
    object and seed): ``benchmarks.intervals.paired_comparison`` of the first against the second, with
    its Holm-adjusted p-value over all the comparisons returned (``p_holm``). units: [{"label",
    "method", "package_version", "splits"}], single evaluations; only those of the table's package
    ``version`` are compared (another version is another simulation of the episodes), the others are
    returned by label."""
    from benchmarks.intervals import holm, paired_comparison

    same = [u for u in units if u["package_version"] == version]
    left_out = [u["label"] for u in units if u["package_version"] != version]
    learned = [u for u in same if u["method"] not in REFERENCES]
    pusher = [u for u in same if u["method"] == "scripted_pusher"]
    pairs = [(u, p) for u in learned for p in pusher]
    pairs += [(learned[i], learned[j]) for i in range(len(learned)) for j in range(i + 1, len(learned))]
    out = []
    for split in COLUMNS:
        for first, second in pairs:
            if split not in first["splits"] or split not in second["splits"]:
                continue
            a, b = ({(name, seed): ok for name, seed, ok in zip(s["objects"], s["seeds"], s["success"])}
                    for s in (first["splits"][split], second["splits"][split]))  # fmt: skip
            keys = [k for k in a if k in b]
            if not keys:
                continue
            test = paired_comparison([a[k] for k in keys], [b[k] for k in keys])
            test = {k: round(v, 4) if isinstance(v, float) else v for k, v in test.items()} | {"p": _sig(test["p"])}
            out.append({"split": split, "first": first["label"], "second": second["label"], **test})
    for test, adjusted in zip(out, holm([t["p"] for t in out])):
        test["p_holm"] = _sig(adjusted)
    return out, left_out
