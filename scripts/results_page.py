"""The results page, generated from the committed ledgers ``docs/results/*.json``.

    python scripts/results_page.py                       # writes docs/results.md and README.md's headline
    python scripts/results_page.py --out /tmp/results.md --readme /tmp/README.md   # elsewhere (the test's way)

Every table and figure of ``docs/results.md`` comes from a ledger, so that no number is copied by hand:

- ``learning_<env_id>.json`` (written by ``benchmarks/learning.py --collect``) and
  ``earlier_learning_<env_id>.json`` (the runs summarised before the ledgers existed): one record per
  learning run, its evaluation series, rates, wall time, machine and precision;
- ``final_eval_<env_id>.json`` (``benchmarks/final_eval.py``: every episode) and
  ``earlier_final_eval_<env_id>.json`` (success counts only): the final models on many episodes;
- ``table1_<budget>.json`` (``benchmarks/table1.py``, ``"kind": "table1"``): the paper's Table 1
  protocol at a named budget, every episode of every row, and its summary, rendered by
  ``benchmarks.table1.markdown`` (the tables that command prints), with ``docs/table1_<budget>.png``
  (its learning curves) where it exists; no section without such a ledger;
- any ledger with ``"kind": "table"``: a measurement printed by a benchmark script, with its
  ``command``, ``budget``, ``machine`` and ``precision``, rendered as it is.

The README's headline table (between the ``<!-- results:headline -->`` markers) is the page's first
table, rewritten by the same command. The page shows the committed figures ``docs/*.png`` beside the
tables they belong to; it draws none itself.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

from benchmarks.common import AGENT_NAMES, wilson_interval
from benchmarks.common import HYBRID_AGENTS as AGENTS  # the order the tables list the agents in

ROOT = Path(__file__).resolve().parents[1]
LEDGERS = ROOT / "docs" / "results"
PAGE = ROOT / "docs" / "results.md"
README = ROOT / "README.md"

SPLITS = ("train", "unseen_instance", "unseen_category")
HEADLINE_SPLITS = ("unseen_category", "unseen_instance", "train")
"""The headline's split columns, in the paper's Table 1 order."""
HEADLINE_TASKS = ("PoseAlignCubePlanar-v0", "PoseAlignPlanar-v0")  # the README headline's learning columns
HEADLINE_TABLE1 = "table1_cpu"  # and its 6D column: the Table 1 ledger of the CPU budget
TASKS = (*HEADLINE_TASKS, "PoseAlign6D-v0")
MACHINES = {
    "Intel(R) Xeon(R) Processor x 2": "a shared 2-core Intel Xeon VM with native bf16",
    "AMD EPYC x 2": "a shared 2-core AMD EPYC VM (Zen 3, AVX2 only: no native bf16, so the CPU preset runs float32)",
    "AMD EPYC (family 25, model 17) x 2": "a shared 2-core AMD EPYC VM (Zen 4, native bf16)",
}
BAR = 0.80
"""The success a learning run is read against (first evaluation at or above it)."""

HEADLINE = ("<!-- results:headline -->", "<!-- /results:headline -->")
AGENT_TABLE = ("<!-- results:agents -->", "<!-- /results:agents -->")

AGENT_ROWS = (
    ("hacman", "HACMan's HybridTD3: softmax(Q/T) location, per-point TD3 motion"),
    ("hysac", "hybrid SAC: location policy and tanh-Gaussian motion, two temperatures"),
    ("diff_hysac", "Diff-HySAC: the motion a K = 5 step denoising chain"),
    ("con_hysac", "Con-HySAC: a 1-2 step consistency motion policy"),
    ("hybrid_diff_td3", "HybridTD3 with the diffusion actor"),
    ("hybrid_con_td3", "HybridTD3 with the consistency actor"),
)
"""The README's agents table: file stem and a one-line description (the algorithms: docs/agents.md)."""


def read_ledgers(folder: Path = LEDGERS) -> dict[str, dict]:
    """{file stem: ledger} for every ledger, in name order. A ledger is ``{"env_id": str | None,
    "runs": [record, ...], ...}``, the format ``benchmarks/common.py``'s ``read_ledger`` reads."""
    books = {}
    for path in sorted(folder.glob("*.json")):
        book = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(book.get("runs"), list) or "env_id" not in book:
            raise ValueError(f"{path}: a ledger needs 'env_id' and a list 'runs'")
        books[path.stem] = book
    return books


def rate(successes: int, n: int) -> str:
    lo, hi = wilson_interval(successes, n)
    return f"{successes / n:.3f} [{lo:.2f}, {hi:.2f}]"


def table(header: list[str], rows: list[list]) -> list[str]:
    cell = lambda v: "-" if v is None else str(v).replace("|", "/")
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join(cell(v) for v in row) + " |" for row in rows
    ]


def agent_order(record: dict) -> tuple:
    agent = record["agent"]
    return (AGENTS.index(agent) if agent in AGENTS else len(AGENTS), agent, record["seed"], record.get("precision", ""))


def machine_of(record: dict) -> str:
    return record.get("machine") or "not recorded"


def machines_line(records: list[dict]) -> str:
    found = sorted({machine_of(r) for r in records})
    return "; ".join(f"`{m}`" + (f" ({MACHINES[m]})" if m in MACHINES else "") for m in found)


# --- learning runs -------------------------------------------------------------------------------------


def learning_runs(books: dict, env_id: str) -> list[dict]:
    """The learning records of ``env_id``, the ledger's and the earlier ones, in agent order."""
    runs = []
    for stem in (f"learning_{env_id}", f"earlier_learning_{env_id}"):
        for r in books.get(stem, {}).get("runs", []):
            runs.append({**r, "ledger": stem})
    return sorted(runs, key=agent_order)


def first_at_bar(record: dict) -> str | None:
    for step, value in record.get("eval_success") or []:
        if value >= BAR - 1e-9:
            return f"{step // 1000}k"
    return None


def hours(seconds: float | None) -> str | None:
    return None if seconds is None else f"{seconds / 3600:.2f} h"


def package_versions(books: dict, stems: set[str]) -> str:
    """"package 0.2.0" (or "packages 0.2.0, 0.3.0"): the physics versions of these ledgers."""
    versions = sorted({books[s]["package_version"] for s in stems})
    return f"package{'s' if len(versions) > 1 else ''} {', '.join(versions)}"


def learning_version(books: dict) -> str:
    """The package version of the headline's learning ledgers (they must share one)."""
    versions = {books[f"learning_{t}"]["package_version"] for t in HEADLINE_TASKS if f"learning_{t}" in books}
    if len(versions) > 1:
        raise ValueError(f"the headline's learning ledgers mix package versions {sorted(versions)}")
    return versions.pop() if versions else ""


def learning_section(books: dict, env_id: str) -> list[str]:
    runs = learning_runs(books, env_id)
    if not runs:
        return []
    planar = any(r.get("final_unseen_instance_success") is not None for r in runs)
    out = [f"### Learning runs: `{env_id}`", ""]
    for png in (f"learning_{env_id}.png", f"learning_{env_id}_ledger.png"):
        if (ROOT / "docs" / png).is_file():
            out += [f"![learning curves, {env_id}]({png})", ""]
    out += [
        f"Budget: `--preset cpu` (tiny PointNet, 200 + 200 points, 0.5 updates per transition), "
        f"{max(r.get('env_steps') or 0 for r in runs) // 1000}k env steps, deterministic evaluation every 5k steps "
        f"({'32 episodes per split' if planar else '20 episodes'}). Machines: {machines_line(runs)}. "
        "Precision and torch threads per run (a run in another precision or at another thread count is another run). "
        f"Physics: {package_versions(books, {r['ledger'] for r in runs})}. "
        f"Ledgers: {', '.join(sorted({'`' + r['ledger'] + '.json`' for r in runs}))}.",
        "",
    ]
    header = ["agent", "seed", "precision", "threads", "machine", "env steps", "final success (train)"]
    header += ["unseen instance", "unseen category"] if planar else []
    header += ["final distance"] + ([] if planar else [f"first >= {BAR:.2f}"]) + ["wall time", "env steps/s", "updates/s"]
    header += ["code", "checkpoints"]
    rows = []
    for r in (r for r in runs if r.get("finished")):
        row = [AGENT_NAMES.get(r["agent"], r["agent"]), r["seed"], r.get("precision"), r.get("torch_threads", 1),
               f"`{machine_of(r)}`", f"{(r.get('env_steps') or 0) // 1000}k" if r.get("env_steps") else None,
               _f2(r.get("final_eval_success"))]  # fmt: skip
        if planar:
            row += [_f2(r.get("final_unseen_instance_success")), _f2(r.get("final_unseen_category_success"))]
        distance = r.get("final_eval_distance_m")
        row += [None if distance is None else f"{100 * distance:.1f} cm"] + ([] if planar else [first_at_bar(r)])
        row += [hours(r.get("wall_time_s")), _f1(r.get("env_steps_per_s")), _f1(r.get("updates_per_s"))]
        row += [code_of(r), checkpoints_of(r)]
        rows.append(row)
    out += table(header, rows) + [""]
    out += unfinished_note(runs)
    out += ["`code`: the commit(s) a run ran on (`-dirty`: with uncommitted changes). `checkpoints`: the interval "
            "and the rule; under `reset` (every run before env snapshots) each checkpoint cut the running episodes, "
            "so the interval is part of the run's numbers; under `snapshot` it is not.", ""]
    random = books.get(f"learning_{env_id}", {}).get("random_policy")
    if random:
        out += [f"The random policy: {random['success']:.2f} success, {100 * random['final_distance']:.1f} cm final "
                f"distance ({random['episodes']} episodes).", ""]  # fmt: skip
    series = [r for r in runs if r.get("eval_success")]
    if series:
        steps = sorted({s for r in series for s, _ in r["eval_success"]})
        out += [f"Deterministic success on train at each evaluation ({env_id}):", ""]
        rows = []
        for r in series:
            by_step = dict((s, v) for s, v in r["eval_success"])
            rows.append([AGENT_NAMES.get(r["agent"], r["agent"]), r["seed"], r.get("precision")]
                        + [_f2(by_step.get(s)) for s in steps])  # fmt: skip
        out += table(["agent", "seed", "precision"] + [f"{s // 1000}k" for s in steps], rows) + [""]
    return out


def unfinished_note(runs: list[dict]) -> list[str]:
    """The sentence on the runs the table leaves out, those that did not finish: each with its last
    evaluation, and how many stopped before their first."""
    stopped = [r for r in runs if not r.get("finished")]
    measured = [r for r in stopped if r.get("eval_success")]
    if not stopped:
        return []
    parts = [f"{AGENT_NAMES.get(r['agent'], r['agent'])} seed {r['seed']} ({r.get('precision')}, stopped at "
             f"{r['eval_success'][-1][0] // 1000}k env steps, train success {r['eval_success'][-1][1]:.2f} at its "
             "last evaluation)" for r in measured]  # fmt: skip
    if len(stopped) > len(measured):
        n = len(stopped) - len(measured)
        parts.append(f"{n} run{'s' * (n > 1)} stopped before {'their' if n > 1 else 'its'} first evaluation")
    return [f"Not in the table, as they did not finish: {'; '.join(parts)}.", ""]


def code_of(record: dict) -> str:
    versions = record.get("code_version") or []
    known = [v for v in versions if v not in ("not recorded", "unknown")]
    if not known:
        return "not recorded"
    return ", ".join(f"`{v[:10]}{'-dirty' if v.endswith('-dirty') else ''}`" for v in known)


def checkpoints_of(record: dict) -> str:
    if "checkpoint_every" not in record:
        return "not recorded"
    if not record["checkpoint_every"]:
        return "none"
    return f"every {record['checkpoint_every']} ({record['checkpoint_rule']})"


def _f2(x):
    return None if x is None else f"{x:.2f}"


def _f1(x):
    return None if x is None else f"{x:.1f}"


def wall_times(books: dict, env_id: str = "PoseAlignCubePlanar-v0") -> dict[str, tuple[float, float]]:
    """{agent: (fewest, most) hours} of the finished learning runs of ``env_id``."""
    found = defaultdict(list)
    for r in learning_runs(books, env_id):
        if r.get("finished") and r.get("wall_time_s"):
            found[r["agent"]].append(r["wall_time_s"] / 3600)
    return {a: (min(v), max(v)) for a, v in found.items()}


# --- final evaluations ---------------------------------------------------------------------------------


def final_runs(books: dict, env_id: str) -> list[dict]:
    """Final-evaluation records of ``env_id`` as {agent, seed, precision, episodes, machine, splits:
    {split: (successes, episodes, mean distance m or None)}}, in agent order."""
    runs = []
    for stem in (f"final_eval_{env_id}", f"earlier_final_eval_{env_id}"):
        for r in books.get(stem, {}).get("runs", []):
            splits = {}
            for split, s in r["splits"].items():
                if "success" in s:
                    distance = sum(s["distance"]) / len(s["distance"]) if s.get("distance") else None
                    splits[split] = (round(sum(s["success"])), len(s["success"]), distance)
                else:
                    splits[split] = (s["successes"], s["episodes"], None)
            runs.append({"agent": r["agent"], "seed": r["seed"], "precision": r["precision"], "episodes": r["episodes"],
                         "machine": r.get("machine"), "splits": splits, "ledger": stem})  # fmt: skip
    return sorted(runs, key=lambda r: (r["episodes"],) + agent_order(r))


def pooled(runs: list[dict]) -> dict[tuple, dict]:
    """{(agent, precision, episodes): {"seeds": [...], split: (successes, episodes, distance or None)}}."""
    groups = defaultdict(list)
    for r in runs:
        groups[(r["agent"], r["precision"], r["episodes"])].append(r)
    out = {}
    for key, group in sorted(groups.items(), key=lambda kv: (AGENTS.index(kv[0][0]), kv[0][1], kv[0][2])):
        entry = {"seeds": sorted(r["seed"] for r in group)}
        for split in group[0]["splits"]:
            cells = [r["splits"][split] for r in group if split in r["splits"]]
            k, n = sum(c[0] for c in cells), sum(c[1] for c in cells)
            d = None if any(c[2] is None for c in cells) else sum(c[2] * c[1] for c in cells) / n
            entry[split] = (k, n, d)
        out[key] = entry
    return out


def final_section(books: dict, env_id: str) -> list[str]:
    runs = final_runs(books, env_id)
    if not runs:
        return []
    splits = [s for s in SPLITS if any(s in r["splits"] for r in runs)]
    out = [f"### Final models: `{env_id}`", "",
           "Each finished run's final model, deterministic, on reset seeds from 100000 on (`python benchmarks/final_eval.py "
           f"--env-id {env_id} --episodes N`); success with its Wilson 95 % interval. Machines: {machines_line(runs)}. "
           f"Physics: {package_versions(books, {r['ledger'] for r in runs})}. "
           f"Ledgers: {', '.join(sorted({'`' + r['ledger'] + '.json`' for r in runs}))}.", ""]  # fmt: skip
    header = ["agent", "seed", "precision", "machine", "episodes"] + [s.replace("_", " ") for s in splits]
    header += ["final distance (train)"]
    rows = []
    for r in runs:
        train = r["splits"].get("train")
        rows.append([AGENT_NAMES[r["agent"]], r["seed"], r["precision"], f"`{machine_of(r)}`", r["episodes"]]
                    + [rate(*r["splits"][s][:2]) if s in r["splits"] else None for s in splits]
                    + [None if train is None or train[2] is None else f"{100 * train[2]:.1f} cm"])  # fmt: skip
    out += table(header, rows) + [""]
    printed = books.get(f"earlier_final_eval_{env_id}", {}).get("pooled_final_distance_cm")
    out += ["Seeds pooled per agent, precision and number of episodes (the seeds' episodes together; another "
            "precision is another run, so it is pooled apart):", ""]  # fmt: skip
    rows = []
    for (agent, precision, episodes), entry in pooled(runs).items():
        train = entry.get("train")
        distance = None if train is None or train[2] is None else f"{100 * train[2]:.1f} cm"
        if distance is None and printed and precision == "bf16" and agent in printed["figure"]:
            distance = f"{printed['figure'][agent]:.1f} cm (as summarised then)"
        rows.append([AGENT_NAMES[agent], precision, episodes, ", ".join(map(str, entry["seeds"]))]
                    + [rate(*entry[s][:2]) if s in entry else None for s in splits] + [distance])  # fmt: skip
    out += table(["agent", "precision", "episodes", "seeds"] + [s.replace("_", " ") for s in splits]
                 + ["final distance (train)"], rows) + [""]  # fmt: skip
    if printed:
        out += [f"Pooled distances marked \"as summarised then\": {printed['seeds']}.", ""]
    return out


# --- the headline --------------------------------------------------------------------------------------


def of_version(books: dict, stem: str, version: str) -> dict:
    """Ledger ``stem`` of package ``version``: ``stem.json``, else ``stem_<version>.json`` ({} if neither)."""
    book = books.get(stem, {})
    return book if book.get("package_version") == version else books.get(f"{stem}_{version}", {})


def scripted(books: dict, label: str, version: str, column: str = "procedural44") -> str | None:
    """The scripted pusher's success on the task row starting with ``label``, on package ``version``."""
    for row in of_version(books, "scripted_baseline", version).get("runs", []):
        if row["task"].startswith(label):
            return row[column].split(" (")[0]
    return None


def table1_rates(books: dict, stem: str = HEADLINE_TABLE1) -> dict[str, str]:
    """{method: "unseen category / unseen instance / train (episodes per split, seeds)"} of a Table 1
    ledger's summary (the deterministic policy, in the paper's column order, from the success counts;
    '-' for a split without episodes); where an agent has several rows (precisions, checkpoint rules),
    each labelled as the table labels it, joined by "; "; {} without the ledger."""
    rows = books.get(stem, {}).get("summary", {}).get("rows", [])
    several = defaultdict(int)
    for row in rows:
        several[row["method"]] += row["kind"] == "learned"
    out: dict[str, str] = {}
    for row in rows:
        cell = " / ".join(f"{row['splits'][s]['k'] / row['splits'][s]['n']:.2f}" if s in row["splits"] else "-"
                          for s in HEADLINE_SPLITS)  # fmt: skip
        counts = sorted({v["n"] for v in row["splits"].values()})
        episodes = f"{'-'.join(map(str, counts))} ep."
        if row["kind"] == "learned":
            seeds = f"{len(row['seeds'])} seed" + ("s" if len(row["seeds"]) > 1 else "")
            name = AGENT_NAMES.get(row["method"], row["method"])
            label = row["label"][len(name):].strip(" ()") if several[row["method"]] > 1 else ""
            label = label or (row["precision"] if several[row["method"]] > 1 else "")
            cell += f" ({label + ': ' if label else ''}{episodes}, {seeds})"
        else:
            cell += f" ({episodes})"
        out[row["method"]] = f"{out[row['method']]}; {cell}" if row["method"] in out else cell
    return out


def _span(values: list[float]) -> str:
    return f"{min(values):.2f}-{max(values):.2f}" if values else "-"


def summary(books: dict) -> list[str]:
    """The page's opening paragraph, from the same ledgers as the headline: what is measured, the
    budget, and the success ranges of the learned agents beside the pusher on each task, with the
    paired tests' verdict on the 6D task."""
    cube = pooled([r for r in final_runs(books, TASKS[0]) if r["episodes"] == 200])
    planar = pooled([r for r in final_runs(books, TASKS[1]) if r["episodes"] == 96])
    cube_rates = [c["train"][0] / c["train"][1] for (_, precision, _), c in cube.items() if precision == "bf16"]
    planar_rates = [p[s][0] / p[s][1] for (_, precision, _), p in planar.items() if precision == "bf16"
                    for s in HEADLINE_SPLITS]  # fmt: skip
    version = learning_version(books)  # the pusher on the learning runs' physics
    unseen = scripted(books, "the same, unseen instances", version)
    pusher_planar = [float(x) for x in [*(unseen or "").split(" / "),
                                        scripted(books, "PoseAlignPlanar-v0 as registered", version)]
                     if x and x != "None"]  # fmt: skip
    text = ("**What this page shows.** The reference agents' final models, trained with `--preset cpu` (a tiny "
            "PointNet, 200 + 200 points, 50k env steps, on shared 2-core CPU machines), beside a scripted planar "
            "pusher and a random policy, on three tasks of rising difficulty: one cube with planar goals, the 44 "
            "procedural objects with planar goals, and the paper's 6D goals on its Table 1 protocol (unseen "
            "category, unseen instance, train). The paper's own budget, 200k env steps with PointNet++ on a GPU, "
            "is not measured here. ")
    text += (f"On the cube the learned agents succeed in {_span(cube_rates)} of episodes (the pusher "
             f"{scripted(books, 'cube-planar', version) or '-'}); with planar goals on the 44 objects in {_span(planar_rates)} "
             f"per split (the pusher {_span(pusher_planar)}).")  # fmt: skip
    book = books.get(HEADLINE_TABLE1)
    if book:
        rows = book["summary"]["rows"]
        learned = [r["splits"][s]["k"] / r["splits"][s]["n"] for r in rows if r["kind"] == "learned"
                   for s in HEADLINE_SPLITS if s in r["splits"]]  # fmt: skip
        pusher = [r["splits"][s]["k"] / r["splits"][s]["n"] for r in rows if r["method"] == "scripted_pusher"
                  for s in HEADLINE_SPLITS if s in r["splits"]]  # fmt: skip
        against = [c for c in book["summary"].get("paired", []) if c["second"] == "scripted planar pusher"]
        apart = [c for c in against if c["p_holm"] < 0.05]
        verdict = ("none differs from the pusher on the same episodes after Holm's correction: at this budget no "
                   "agent does the 6D task better than the scripted pusher" if not apart else
                   f"{len(apart)} of their {len(against)} split comparisons with the pusher differ after Holm's "
                   "correction")  # fmt: skip
        text += f" With 6D goals they succeed in {_span(learned)} per split (the pusher {_span(pusher)}), and {verdict}."
    return [text, ""]


def headline(books: dict) -> list[str]:
    """The page's first table: the bf16 final models of both learned tasks, seeds pooled, and the
    Table 1 ledger's 6D rows where it exists, beside the scripted pusher and the random policy."""
    cube = pooled([r for r in final_runs(books, TASKS[0]) if r["episodes"] == 200])
    planar = pooled([r for r in final_runs(books, TASKS[1]) if r["episodes"] == 96])
    book, six = books.get(HEADLINE_TABLE1), table1_rates(books)
    rows = []
    for agent in AGENTS:
        c, p = cube.get((agent, "bf16", 200)), planar.get((agent, "bf16", 96))
        rows.append([AGENT_NAMES[agent],
                     None if c is None else f"{rate(*c['train'][:2])} ({len(c['seeds'])})",
                     None if p is None else f"{' / '.join(f'{p[s][0] / p[s][1]:.2f}' for s in HEADLINE_SPLITS)} "
                                            f"({len(p['seeds'])})",
                     six.get(agent)])  # fmt: skip
    # the pusher on the learning runs' physics: a headline row of another package version would not compare
    version = learning_version(books)
    unseen = scripted(books, "the same, unseen instances", version)  # "unseen instance / unseen category"
    rows.append(["scripted planar pusher", scripted(books, "cube-planar", version),
                 None if unseen is None else " / ".join([*unseen.split(" / ")[::-1],
                                                         scripted(books, "PoseAlignPlanar-v0 as registered", version)]),
                 six.get("scripted_pusher")])  # fmt: skip
    randoms = [books.get(f"learning_{t}", {}).get("random_policy") for t in HEADLINE_TASKS]
    rows.append(["random policy"] + [None if r is None else f"{r['success']:.2f}" for r in randoms] + [None])
    if not book:  # no 6D column without a Table 1 ledger
        rows = [row[:-1] for row in rows]
    header = ["agent", "`PoseAlignCubePlanar-v0`: success, 200 episodes (seeds)",
              "`PoseAlignPlanar-v0`: unseen category / unseen instance / train, 96 episodes each (seeds)"]
    note = ("Final models after 50k env steps with `--preset cpu`, seeds pooled (95 % Wilson interval on the cube), on "
            "shared 2-core CPU VMs. The cube and planar columns: bf16, the pusher and the random policy on 100 episodes; "
            f"physics of package {version}.")
    if book:
        header.append("`PoseAlign6D-v0`, Table 1 protocol: unseen category / unseen instance / train "
                      "(episodes per split, seeds)")
        precision = sorted({r["precision"] for r in book["summary"]["rows"] if r["kind"] == "learned"})
        note += (" The 6D column: the deterministic policy on the paper's Table 1 protocol at the `cpu` budget "
                 f"({', '.join(precision) or '-'}; seeds pooled only under one checkpoint rule; the paper's own figures, at 200k env steps with its network on a "
                 "GPU, are beside ours in the results page's Table 1 section); '-' where no run has finished.")
    return table(header, rows) + ["", note]


def agent_wall_times(books: dict) -> dict[str, str]:
    """{agent: "a-b h"}: the finished cube runs' wall time with ``--preset cpu``, for the README."""
    return {a: f"{lo:.1f}-{hi:.1f} h" if f"{lo:.1f}" != f"{hi:.1f}" else f"{lo:.1f} h"
            for a, (lo, hi) in wall_times(books).items()}  # fmt: skip


# --- the paper's Table 1 protocol ---------------------------------------------------------------------


def table1_section(books: dict) -> tuple[list[str], set[str]]:
    """The Table 1 ledgers' section (``benchmarks/table1.py``'s report of each, its curves beside
    it) and their stems; nothing when there is none."""
    stems = [stem for stem, book in books.items() if book.get("kind") == "table1"]
    if not stems:
        return [], set()
    from benchmarks.pipeline.report import markdown  # the report table1.py prints, from the ledger's summary

    out = ["## Table 1: 6D goals, the paper's protocol", ""]
    for stem in stems:
        lines = markdown(books[stem], level="###")
        if (ROOT / "docs" / f"{stem}.png").is_file():  # after the heading: the learning curves of its runs
            lines[2:2] = [f"![learning curves, {stem}]({stem}.png)", ""]
        out += lines + [f"Ledger: `{stem}.json`.", ""]
    return out, set(stems)


# --- generic tables ------------------------------------------------------------------------------------


def generic_section(stem: str, book: dict) -> list[str]:
    superseded = stem.endswith(f"_{book['package_version']}")  # kept beside a newer measurement of its stem
    title = f"{book['title']} (package {book['package_version']}, superseded)" if superseded else book["title"]
    out = [f"### {title}", "",
           f"`{book['command']}`", "",
           f"Budget: {book['budget']}. Machine: {book['machine']}. Precision: {book['precision']}. "
           f"Physics: package {book['package_version']}. Ledger: `{stem}.json`.", ""]  # fmt: skip
    if book.get("notes"):
        out += [book["notes"], ""]
    columns = book["columns"]
    return out + table(columns, [[r.get(c) for c in columns] for r in book["runs"]]) + [""]


GROUPS = (
    ("The policies inside", ("diversity_PoseAlignCubePlanar-v0", "motion_entropy_PoseAlignCubePlanar-v0", "chain_noise",
                             "td3_saturation_PoseAlignCubePlanar-v0"),
     ("motion_entropy_PoseAlignCubePlanar-v0.png",)),
    ("DiffSAC on ordinary continuous control", ("diffsac_InvertedPendulum-v5", "diffsac_speed"),
     ("diffsac_invertedpendulum.png",)),
    ("How the planar policies fail", ("face_changes_PoseAlignPlanar-v0", "face_change_misses_PoseAlignPlanar-v0"),
     ("hacman_planar_tape_toppled.png",)),
    ("Baselines and solvability", ("scripted_baseline", "solvability", "solvability_categories_procedural44",
                                   "scripted_baseline_0.2.0", "solvability_0.2.0",
                                   "solvability_categories_procedural44_0.2.0"),
     ("stand_up.png", "cube_side.png", "cup_righted.png")),
    ("What a poke can do", ("soak", "primitive", "primitive_categories_procedural44", "primitive_0.2.0",
                            "primitive_categories_procedural44_0.2.0"), ()),
    ("Speed", ("env_speed", "env_speed_0.2.0", "policy_speed_bf16", "policy_speed_fp32", "agent_speed",
               "network_speed", "learner_speed", "object_library"), ()),
)


def page(books: dict) -> str:
    out = ["# Results", "",
           "<!-- Generated by `python scripts/results_page.py` from docs/results/*.json: edit the ledgers, not this page. -->",
           "", *summary(books),
           "Every table here is rendered from a ledger in [`docs/results/`](results/) (a measurement's records, with "
           "the command that produced them, its budget, machine and precision), by `python scripts/results_page.py`; "
           "`tests/test_results_page.py` fails when this page differs from what the ledgers give. How each figure "
           "bears on a design choice: [design.md](design.md).", "",
           "## Headline", ""]  # fmt: skip
    out += headline(books) + [""]
    out += ["## Learning", ""]
    for env_id in TASKS:
        out += learning_section(books, env_id) + final_section(books, env_id)
    done = {f"{k}_{t}" for k in ("learning", "earlier_learning", "final_eval", "earlier_final_eval") for t in TASKS}
    lines, stems = table1_section(books)
    out += lines
    done |= stems
    for title, stems, figures in GROUPS:
        out += [f"## {title}", ""]
        for png in figures:
            if (ROOT / "docs" / png).is_file():
                out += [f"![{Path(png).stem.replace('_', ' ')}]({png})", ""]
        for stem in stems:
            if stem in books:
                out += generic_section(stem, books[stem])
                done.add(stem)
    rest = [s for s in books if s not in done]
    if rest:
        out += ["## Other measurements", ""]
        for stem in rest:
            if books[stem].get("kind") == "table":
                out += generic_section(stem, books[stem])
            else:
                raise ValueError(f"{stem}.json: no renderer for this ledger (give it \"kind\": \"table\")")
    return "\n".join(out).rstrip() + "\n"


def replace_block(text: str, markers: tuple[str, str], lines: list[str]) -> str:
    """``text`` with the lines between ``markers`` replaced by ``lines``.

    Raises:
        ValueError: the markers are not in ``text``, once each, in order."""
    begin, end = markers
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"README: needs one {begin} ... {end} block")
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    return head + begin + "\n" + "\n".join(lines) + "\n" + end + tail


def agents_table(books: dict) -> list[str]:
    """The README's agents table, with each agent's wall time from the cube ledgers."""
    walls = agent_wall_times(books)
    rows = [[f"[`agents/{a}.py`](agents/{a}.py)", text, f"`python agents/{a}.py --seed 1`",
             f"`python agents/{a}.py --preset cpu --seed 1`", walls.get(a), "not measured yet"]
            for a, text in AGENT_ROWS]  # fmt: skip
    diffsac = {r["policy"].split(" (")[0]: r["wall time per run"]
               for r in books.get("diffsac_InvertedPendulum-v5", {}).get("runs", [])}  # fmt: skip
    rows.append(["[`agents/diffsac.py`](agents/diffsac.py)", "DiffSAC on state-vector tasks (Gaussian switch: CleanRL's SAC)",
                 "`python agents/diffsac.py --env-id Hopper-v5 --seed 1`",
                 "`python agents/diffsac.py --env-id InvertedPendulum-v5 --total-timesteps 20000 --hidden-dim 128`",
                 " / ".join(f"{v} ({k.split(',')[0]})" for k, v in diffsac.items()) or None, "not measured yet"])
    return table(["file", "algorithm", "paper setting (GPU)", "CPU setting", "wall time, CPU setting", "wall time, GPU"],
                 rows) + ["", "CPU setting: `PoseAlignCubePlanar-v0`, 50k env steps, on a shared 2-core CPU VM at one "
                          "or two torch threads (the range over the ledgers' finished runs and machines; "
                          "[results](docs/results.md)); DiffSAC's: `InvertedPendulum-v5`, 20k env steps. The paper setting is "
                          "`PoseAlign6D-v0`, 200k env steps (DiffSAC: `Hopper-v5`, 1M)."]  # fmt: skip


def readme(books: dict, text: str) -> str:
    return replace_block(replace_block(text, HEADLINE, headline(books)), AGENT_TABLE, agents_table(books))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ledgers", type=Path, default=LEDGERS)
    parser.add_argument("--out", type=Path, default=PAGE, help=f"the page (default {PAGE.relative_to(ROOT)})")
    parser.add_argument("--readme", type=Path, default=README,
                        help="the README whose headline block is rewritten (read from the checkout's README.md)")
    a = parser.parse_args(argv)
    books = read_ledgers(a.ledgers)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(page(books), encoding="utf-8")
    a.readme.write_text(readme(books, README.read_text(encoding="utf-8")), encoding="utf-8")
    print(f"wrote {a.out} and the headline of {a.readme} from {len(books)} ledgers")


if __name__ == "__main__":
    main()
