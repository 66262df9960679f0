"""experiments/motion_entropy.py end to end on short tiny runs of both chain agents, one per
estimator and named by --exp-name as the comparison names them (the figures of trained runs are in
the committed ledger, docs/results/)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import load_agent, small_args

from benchmarks import common
from experiments import motion_entropy
from scripts import results_page


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("motion_entropy")
    cwd = os.getcwd()
    os.chdir(folder)  # train() writes runs/{run_name} into the working folder
    try:
        made = []
        for name, estimator in (("diff_hysac", "last_step"), ("con_hysac", "path")):
            agent = load_agent(name)
            args = small_args(agent, total_timesteps=90, learning_starts=60, save_model=True,
                              motion_entropy=estimator, exp_name=f"{name}_{estimator}")  # fmt: skip
            made.append(folder / agent.train(args)["run_dir"])
    finally:
        os.chdir(cwd)
    return made


def test_the_agent_of_a_model_file_is_read_from_its_exp_name():
    allowed = ("hysac", "diff_hysac", "con_hysac")
    assert common.agent_of_model("runs/x/diff_hysac_last_step.cleanrl_model", allowed) == "diff_hysac"
    assert common.agent_of_model("con_hysac.cleanrl_model", allowed) == "con_hysac"
    assert common.agent_of_model("hysac_2.cleanrl_model", allowed) == "hysac"
    with pytest.raises(ValueError, match="hacman.cleanrl_model is not a model of hysac, diff_hysac, con_hysac"):
        common.agent_of_model("hacman.cleanrl_model", allowed)
    with pytest.raises(ValueError, match="diff_hysacx"):  # a prefix is the agent's only when "_" follows
        common.agent_of_model("diff_hysacx.cleanrl_model", allowed)


@pytest.mark.slow
def test_the_comparison_reads_each_run_and_writes_a_ledger_the_results_page_renders(runs, tmp_path, capsys):
    ledger = tmp_path / "motion_entropy.json"
    argv = [str(r) for r in runs] + ["--states", "2", "--samples", "16", "--episodes", "2", "--ledger", str(ledger),
                                     "--figure", str(tmp_path / "motion_entropy.png")]
    assert motion_entropy.main(argv) == 0
    book = json.loads(ledger.read_text())
    assert book["kind"] == "table" and book["env_id"] == "PoseAlignCubePlanar-v0"
    assert [(r["agent"], r["estimator"]) for r in book["runs"]] == [("Con-HySAC", "path"), ("Diff-HySAC", "last_step")]
    assert all(set(r) == set(motion_entropy.COLUMNS) for r in book["runs"])
    assert [r["run"] for r in book["records"]] == [r["run"] for r in book["runs"]]
    for r in book["records"]:
        assert 0.0 < r["alpha_m_min"] <= r["alpha_m_final"]
        assert np.isfinite(r["estimate_at_best"]) and np.isfinite(r["knn_at_best"])
        assert r["env_steps"] == 90 and 0.0 <= r["success_final"] <= 1.0
        assert r["series"]["alpha_m"] and r["series"]["motion_entropy"]
        for slot in ("final_model", "final_model_stochastic"):  # the deterministic policy and the stochastic one
            assert r[slot]["episodes"] == 2 and 0.0 <= r[slot]["lo"] <= r[slot]["success"] <= r[slot]["hi"] <= 1.0
    # the same runs again: the same figures (seeded samples), the rows replaced, not added
    first = book["runs"]
    assert motion_entropy.main(argv) == 0
    assert json.loads(ledger.read_text())["runs"] == first
    assert "Diff-HySAC" in "\n".join(results_page.generic_section("motion_entropy", book))
    assert "at i*: estimate / kNN" in capsys.readouterr().out
    assert (tmp_path / "motion_entropy.png").stat().st_size > 10_000


def test_the_figure_draws_each_run_over_training(tmp_path):
    import matplotlib.image

    records = [{"agent": agent, "estimator": estimator, "seed": 1,
                "series": {"alpha_m": [(s, 0.01 * np.exp(-s / 500)) for s in range(0, 2000, 100)],
                           "motion_entropy": [(s, 3.0 - s / 300) for s in range(0, 2000, 100)]}}
               for agent in ("diff_hysac", "con_hysac") for estimator in ("path", "last_step")]  # fmt: skip
    motion_entropy.plot(records, tmp_path / "f.png")
    image = matplotlib.image.imread(tmp_path / "f.png")
    assert image.shape[0] > 300 and image.shape[1] > 900
    # lines were drawn: the image is not only the white background and the axes
    assert (image[..., :3].std(-1) > 0.1).mean() > 0.002


def test_bad_arguments_are_named(tmp_path):
    with pytest.raises(ValueError, match="--samples: must be >= 4"):
        motion_entropy.main([str(tmp_path), "--samples", "3"])
    with pytest.raises(ValueError, match="--episodes: must be >= 0"):
        motion_entropy.main([str(tmp_path), "--episodes", "-1"])
    with pytest.raises(ValueError, match="holds 0 model files"):
        motion_entropy.main([str(tmp_path)])
