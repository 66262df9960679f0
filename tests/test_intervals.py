"""The statistics of Table 1: paired comparisons (Newcombe's interval, exact McNemar), Holm's
adjustment and the object-level bootstrap, and how the summary applies them to rows that share
their episodes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from benchmarks.intervals import holm, object_bootstrap, paired_comparison
from benchmarks.pipeline.report import markdown
from benchmarks.pipeline.summary import summarise


def _pairs(both: int, first_only: int, second_only: int, neither: int) -> tuple[list, list]:
    first = [1] * both + [1] * first_only + [0] * second_only + [0] * neither
    second = [1] * both + [0] * first_only + [1] * second_only + [0] * neither
    return first, second


def test_mcnemars_p_is_the_exact_binomial_test_of_the_discordant_episodes():
    t = paired_comparison(*_pairs(12, 37, 12, 139))
    assert (t["n"], t["both"], t["first_only"], t["second_only"], t["neither"]) == (200, 12, 37, 12, 139)
    assert t["diff"] == pytest.approx(25 / 200)
    assert t["p"] == pytest.approx(2 * binom.cdf(12, 49, 0.5))  # two-sided, 12 of 49 discordant
    assert t["lo"] < t["diff"] < t["hi"] and t["lo"] > 0  # a difference the paired interval resolves
    swapped = paired_comparison(*_pairs(12, 37, 12, 139)[::-1])
    assert (swapped["diff"], swapped["lo"], swapped["hi"], swapped["p"]) == pytest.approx(
        (-t["diff"], -t["hi"], -t["lo"], t["p"]))
    same = paired_comparison(*_pairs(5, 0, 0, 15))
    assert (same["diff"], same["p"]) == (0.0, 1.0) and same["lo"] <= 0 <= same["hi"]
    for bad in (([1, 0], [1]), ([], []), ([2, 0], [1, 0])):
        with pytest.raises(ValueError, match="first, second"):
            paired_comparison(*bad)


def test_the_paired_interval_is_newcombes_method_10():
    # Newcombe (1998), Statistics in Medicine 17:2635, Table II, example (a): 36 both, 12 and 2 discordant
    t = paired_comparison(*_pairs(36, 12, 2, 0))
    assert (t["diff"], round(t["lo"], 4), round(t["hi"], 4)) == (pytest.approx(0.2), 0.0569, 0.3404)


def test_the_paired_interval_covers_the_true_difference_95_percent_of_the_time():
    """Two correlated policies (as rows on the same episodes are) with success 0.12 and 0.08."""
    rng = np.random.default_rng(7)
    covered, runs = 0, 1000
    for _ in range(runs):
        u = rng.random(200)
        first, second = (u < 0.12).astype(float), ((u < 0.05) | ((u > 0.5) & (u < 0.53))).astype(float)
        t = paired_comparison(first, second)
        covered += t["lo"] <= 0.04 <= t["hi"]
    assert 0.93 <= covered / runs <= 0.98


def test_holm_multiplies_the_ith_smallest_p_by_the_tests_left_and_keeps_the_order():
    assert holm([0.01, 0.04, 0.03, 0.5]) == pytest.approx([0.04, 0.09, 0.09, 0.5])
    assert holm([0.2, 0.001]) == pytest.approx([0.2, 0.002])
    assert holm([0.9, 0.4]) == pytest.approx([0.9, 0.8]) and holm([0.9, 0.8]) == [1.0, 1.0]  # monotone, at most 1
    with pytest.raises(ValueError, match="pvalues"):
        holm([0.1, 1.5])


def test_the_object_bootstrap_sees_the_spread_between_objects_and_between_seeds():
    objects = [f"o{i % 5}" for i in range(200)]
    even = [1.0 if (i // 5) % 10 == 0 else 0.0 for i in range(200)]  # 4 of 40 on every object
    lumped = [1.0 if objects[i] == "o0" and i < 100 else 0.0 for i in range(200)]  # 20 of 40 on one object
    lo_even, hi_even = object_bootstrap([even], objects, np.random.default_rng(0))
    lo_lump, hi_lump = object_bootstrap([lumped], objects, np.random.default_rng(0))
    assert lo_even == hi_even == pytest.approx(0.1)  # the same rate on every object: nothing to resample
    assert lo_lump == 0.0 and hi_lump >= 0.3  # all of a 10 % rate on one object of five
    # two seeds on the same episodes, one at 10 % on every object, one solving nothing: the seeds'
    # spread widens the interval that the objects alone would leave at a point
    lo_two, hi_two = object_bootstrap([even, [0.0] * 200], objects, np.random.default_rng(0))
    assert lo_two < 0.04 and hi_two > 0.06
    assert object_bootstrap([even, even], objects, np.random.default_rng(0)) == pytest.approx((0.1, 0.1))
    assert object_bootstrap([lumped], objects, np.random.default_rng(3)) == object_bootstrap(
        [lumped], objects, np.random.default_rng(3))  # seeded: the same draws give the same interval
    with pytest.raises(ValueError, match="successes"):
        object_bootstrap([even[:10]], objects, np.random.default_rng(0))


def test_the_summary_compares_single_evaluations_on_shared_episodes_with_holm():
    from tests.test_table1 import _book

    book = _book()
    paired = book["summary"]["paired"]
    pairs = [(t["split"], t["first"], t["second"]) for t in paired]
    # HACMan's two seeds are one row but compared seed by seed; unseen category (the paper's first) first
    assert pairs[:3] == [("unseen_category", "HACMan seed 1", "scripted planar pusher"),
                         ("unseen_category", "HACMan seed 2", "scripted planar pusher"),
                         ("unseen_category", "HACMan seed 1", "HACMan seed 2")]  # fmt: skip
    assert len(paired) == 6 and book["summary"]["statistics"]["comparisons"] == 6
    seed1 = paired[0]  # seed 1 [1, 1, 0, 1] against the pusher [0, 1, 0, 0]
    assert (seed1["both"], seed1["first_only"], seed1["second_only"], seed1["neither"]) == (1, 2, 0, 1)
    assert seed1["p"] == pytest.approx(0.5) and seed1["diff"] == pytest.approx(0.5)
    assert [t["p_holm"] for t in paired] == pytest.approx(holm([t["p"] for t in paired]), abs=1e-3)
    # a pusher of another package version is another simulation: not compared, and named
    book["package_version"] = "0.3.0"
    for run in book["runs"]:
        run["evaluation_code"] = {"package_version": "0.3.0"}
    book["references"]["scripted_pusher"]["config"]["package_version"] = "0.2.0"
    summary = summarise(book)
    assert [t["second"] for t in summary["paired"]] == ["HACMan seed 2", "HACMan seed 2"]
    assert summary["statistics"]["left_out_of_comparisons"] == ["scripted planar pusher"]
    report = "\n".join(markdown({**book, "summary": summary}))
    assert "| 0.2.0 (another version: not compared) |" in report
    assert "Left out (another package version than the table's" in report


def test_the_rows_pool_only_seeds_of_one_checkpoint_rule_and_carry_their_object_interval():
    from tests.test_table1 import _book

    book = _book()
    book["runs"][0]["checkpoint_rule"], book["runs"][1]["checkpoint_rule"] = "reset", "snapshot"
    rows = summarise(book)["rows"]
    assert [(r["label"], r["seeds"]) for r in rows[:2]] == [("HACMan (reset checkpoints)", [1]),
                                                             ("HACMan (snapshot checkpoints)", [2])]  # fmt: skip
    uc = rows[0]["splits"]["unseen_category"]  # 3 of 4 on objects c_00 (2 of 2), c_01 (1 of 1), d_00 (0 of 1)
    assert uc["objects"] == 3 and 0 <= uc["object_lo"] <= 0.75 <= uc["object_hi"] <= 1
    assert "trained under the older checkpoint rule" in "\n".join(markdown({**book, "summary": summarise(book)}))
