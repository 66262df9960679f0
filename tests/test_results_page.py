"""The results page's promises: docs/results.md (and the README's headline and agents tables) are
exactly what the ledgers docs/results/*.json give, and every ledger says how it was measured."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_page_module():
    from scripts import results_page

    return results_page


def test_the_committed_page_and_readme_are_what_the_ledgers_give(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "scripts" / "results_page.py"), "--out", str(tmp_path / "results.md"),
                    "--readme", str(tmp_path / "README.md")], check=True, capture_output=True)  # fmt: skip
    page = (tmp_path / "results.md").read_text(encoding="utf-8")
    assert page == (ROOT / "docs" / "results.md").read_text(encoding="utf-8"), (
        "docs/results.md differs from the ledgers: run python scripts/results_page.py")
    readme = (tmp_path / "README.md").read_text(encoding="utf-8")
    assert readme == (ROOT / "README.md").read_text(encoding="utf-8"), (
        "README.md's generated tables differ from the ledgers: run python scripts/results_page.py")


def test_every_ledger_is_readable_by_the_benchmarks_reader():
    from benchmarks.common import read_ledger

    paths = sorted((ROOT / "docs" / "results").glob("*.json"))
    assert paths
    for path in paths:
        book = read_ledger(path, json.loads(path.read_text())["env_id"])
        assert isinstance(book["runs"], list) and book["runs"], path.name


def test_every_ledger_names_the_package_version_it_ran_on():
    """A physics change bumps the package version, so a figure without one cannot be placed."""
    import re

    paths = sorted((ROOT / "docs" / "results").glob("*.json"))
    for path in paths:
        version = json.loads(path.read_text()).get("package_version")
        assert isinstance(version, str) and re.fullmatch(r"\d+\.\d+\.\d+", version), path.name


def test_every_table_ledger_names_its_command_budget_machine_and_precision():
    page = _load_page_module()
    books = page.read_ledgers()
    tables = {stem: b for stem, b in books.items() if b.get("kind") == "table"}
    assert tables
    for stem, book in tables.items():
        for field in ("title", "command", "budget", "machine", "precision", "columns"):
            assert book.get(field), f"{stem}.json: no {field!r}"
        assert all(set(r) <= set(book["columns"]) for r in book["runs"]), stem


def test_every_learning_and_final_record_says_its_precision_and_budget():
    page = _load_page_module()
    books = page.read_ledgers()
    for env_id in page.TASKS:
        for r in page.learning_runs(books, env_id):
            assert r["precision"] in ("bf16", "fp32") and "wall_time_s" in r, (env_id, r["agent"], r["seed"])
        for r in page.final_runs(books, env_id):
            assert r["precision"] in ("bf16", "fp32") and r["episodes"] > 0
            assert all(n == r["episodes"] for _, n, _ in r["splits"].values()), (env_id, r["agent"], r["seed"])


def test_the_wilson_interval_is_the_final_evaluations_own():
    page = _load_page_module()
    # 0.935 of 200 episodes, as final_eval.py printed it for a committed run: [0.89, 0.96]
    lo, hi = page.wilson_interval(187, 200)
    assert (round(lo, 2), round(hi, 2)) == (0.89, 0.96)
    assert page.wilson_interval(0, 20)[0] == 0.0 and page.wilson_interval(20, 20)[1] == 1.0


def test_a_readme_without_the_generated_blocks_is_refused():
    page = _load_page_module()
    with pytest.raises(ValueError, match="block"):
        page.replace_block("no markers here", page.HEADLINE, ["x"])


def test_the_headline_6d_column_is_the_table1_ledgers_deterministic_success():
    from benchmarks.common import AGENT_NAMES

    page = _load_page_module()
    books = page.read_ledgers()
    lines = page.headline(books)
    rows = [r for r in books[page.HEADLINE_TABLE1]["summary"]["rows"] if r["kind"] in ("learned", "scripted_pusher")]
    assert any(r["kind"] == "learned" for r in rows)
    for row in rows:
        label = "scripted planar pusher" if row["kind"] == "scripted_pusher" else AGENT_NAMES[row["method"]]
        line = next(x for x in lines if x.startswith(f"| {label} |"))
        six = line.strip("|").split("|")[3].strip()
        # the paper's column order, and the row's own episode count (a pooled row's is its seeds' sum)
        assert page.HEADLINE_SPLITS == ("unseen_category", "unseen_instance", "train")
        want = " / ".join(f"{row['splits'][s]['k'] / row['splits'][s]['n']:.2f}" for s in page.HEADLINE_SPLITS)
        assert want in six and f"{row['splits']['train']['n']} ep." in six, (label, six, want)


def test_the_headline_6d_column_labels_each_precision_and_marks_a_missing_split():
    import copy

    page = _load_page_module()
    books = copy.deepcopy(page.read_ledgers())
    rows = books[page.HEADLINE_TABLE1]["summary"]["rows"]
    methods = [r["method"] for r in rows]
    i = next(i for i, r in enumerate(rows) if methods.count(r["method"]) == 1 and r["kind"] == "learned")
    rows[:] = rows[i:]  # from an agent of one row
    twin = copy.deepcopy(rows[0])  # that agent's row again, as if run in the other precision
    twin["precision"] = "bf16" if twin["precision"] == "fp32" else "fp32"
    twin["splits"]["train"].update(k=100, n=200)
    rows.insert(1, twin)
    del rows[2]["splits"]["train"]
    rates = page.table1_rates(books)
    first, second = rates[rows[0]["method"]].split("; ")
    assert f"({rows[0]['precision']}: " in first and f"({twin['precision']}: " in second
    assert " / 0.50 (" in second and second.endswith(f" seed{'s' if len(twin['seeds']) > 1 else ''})")
    assert rates[rows[2]["method"]].split(" (")[0].endswith(" / -")


def test_the_page_opens_with_what_it_shows_and_its_run_tables_hold_finished_runs_only():
    """A newcomer reads first what is measured, at which budget, and what the figures say; a run that
    did not finish is named under its table (with its last evaluation, if it had one), not a row."""
    results_page = _load_page_module()
    books = results_page.read_ledgers()
    text = results_page.page(books)
    first = text.split("-->", 1)[1].strip().split("\n\n")[0]
    assert first.startswith("**What this page shows.**") and "`--preset cpu`" in first and "200k env steps" in first
    assert "the pusher" in first and "Holm" in first
    env_id = "PoseAlignCubePlanar-v0"
    runs = results_page.learning_runs(books, env_id)
    stub = {"agent": "hysac", "seed": 9, "finished": False, "ledger": runs[0]["ledger"], "precision": "fp32",
            "eval_success": [], "wall_time_s": 60.0, "env_steps": None}  # fmt: skip
    partial = {**stub, "seed": 8, "eval_success": [[5000, 0.25], [10000, 0.5]]}
    books[f"learning_{env_id}"] = {**books[f"learning_{env_id}"],
                                   "runs": [*books[f"learning_{env_id}"]["runs"], stub, partial]}  # fmt: skip
    section = "\n".join(results_page.learning_section(books, env_id))
    rows = [line for line in section.splitlines() if line.startswith("| HySAC |") and "`" in line]  # the runs table
    assert rows and not any(line.startswith(("| HySAC | 9 |", "| HySAC | 8 |")) for line in rows)
    assert ("Not in the table, as they did not finish: HySAC seed 8 (fp32, stopped at 10k env steps, train success "
            "0.50 at its last evaluation); 2 runs stopped before their first evaluation.") in section  # fmt: skip
