"""The learning benchmark's bookkeeping (benchmarks/learning.py, benchmarks/final_eval.py,
scripts/plot_curves.py, the ledgers of benchmarks/common.py): which run folders count and how many
evaluation episodes a task gets; that the speed benchmark's short training samples
(benchmarks/agent_speed.py) stay out of the project's runs/; that the tools which read a saved model
(scripts/record_episode.py, experiments/face_changes.py) replay the agent's own evaluation."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import load_agent, small_args

from agents import hacman, hysac
from benchmarks import agent_speed, final_eval, learning
from benchmarks.common import read_ledger, write_ledger
from experiments import face_changes as face
from scripts import plot_curves, record_episode


def write_run(folder: Path, values: list[float], first_step: int = 5000, bf16: bool = True, threads: int = 1):
    """One event file of evaluations every 5k steps from first_step (a resumed run adds another),
    after the hyperparameters table that an agent writes first."""
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(folder)) as writer:
        writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n|seed|1|\n|bf16|{bf16}|\n|torch_threads|{threads}|")
        for i, v in enumerate(values):
            writer.add_scalar("eval/train_success_rate", v, first_step + i * 5000)


def test_only_the_newest_folder_of_a_seed_counts(tmp_path):
    """A seed restarted from scratch leaves two folders: it is one seed, the newest, not two."""
    write_run(tmp_path / "Env-v0__hysac__1__100", [0.1, 0.2])
    write_run(tmp_path / "Env-v0__hysac__1__200", [0.5, 0.6, 0.7])
    write_run(tmp_path / "Env-v0__hysac__2__150", [0.3])
    write_run(tmp_path / "Other-v0__hysac__1__300", [0.9])
    curves = plot_curves.collect(tmp_path, "Env-v0", "eval/train_success_rate")
    assert list(curves) == ["hysac"] and len(curves["hysac"]) == 2
    (steps1, values1), (steps2, values2) = curves["hysac"]
    np.testing.assert_allclose(values1, [0.5, 0.6, 0.7], rtol=1e-6)
    np.testing.assert_allclose(values2, [0.3], rtol=1e-6)
    np.testing.assert_array_equal(steps1, [5000, 10000, 15000])


def test_the_ledger_keeps_finished_runs_whose_folders_are_gone_and_plots_like_the_folders(tmp_path):
    """learning.py --collect merges what runs/ holds into the committed ledger: a seed not on this
    machine stays, a found run replaces its seed's record unless it is a restart still running
    over a finished one; plot_curves reads the ledger's series as it reads the folders."""
    def rec(agent, seed, finished, series, precision="bf16"):
        return {"agent": agent, "seed": seed, "precision": precision, "finished": finished, "eval_success": series}

    kept = [rec("hysac", 1, True, [[5000, 0.5], [10000, 0.9]]), rec("hacman", 2, False, [[5000, 0.1]])]
    found = [rec("hacman", 2, True, [[5000, 0.2], [10000, 0.8]]), rec("hysac", 1, False, [[5000, 0.0]]),
             rec("diff_hysac", 3, False, [[5000, 0.3]]), rec("my_agent", 1, True, [[5000, 0.4]])]  # fmt: skip
    merged = learning.merge_records(kept, found)
    order = [("hacman", 2), ("hysac", 1), ("diff_hysac", 3), ("my_agent", 1)]
    assert [(r["agent"], r["seed"]) for r in merged] == order
    assert merged[0] is found[0] and merged[1] is kept[0]  # finished replaces; a running restart does not
    again = learning.merge_records(merged, [rec("hysac", 1, True, [[5000, 0.7]])])
    assert again[1]["eval_success"] == [[5000, 0.7]]
    # the same seed in the other precision is a record of its own, after the first
    fp32 = learning.merge_records(again, [rec("hysac", 1, True, [[5000, 0.4]], "fp32")])
    assert [learning.run_key(r) for r in fp32[1:3]] == [("hysac", 1, "bf16"), ("hysac", 1, "fp32")]
    assert fp32[1] is again[1] and len(fp32) == len(again) + 1

    ledger = tmp_path / "learning_Env-v0.json"
    series = [[5000, 0.5], [10000, 0.6], [15000, 0.7]]
    ledger.write_text(json.dumps({"env_id": "Env-v0", "runs": [rec("hysac", 1, True, series)]}))
    write_run(tmp_path / "Env-v0__hysac__1__100", [0.5, 0.6, 0.7])
    (steps, values), = plot_curves.collect_ledger(ledger, "Env-v0", "eval/train_success_rate")["hysac"]
    ((tb_steps, tb_values),) = plot_curves.collect(tmp_path, "Env-v0", "eval/train_success_rate")["hysac"]
    np.testing.assert_array_equal(steps, tb_steps)
    np.testing.assert_allclose(values, tb_values, rtol=1e-6)  # TensorBoard stores float32
    with pytest.raises(ValueError, match="env_id: .* is the ledger of 'Env-v0', not 'Other-v0'"):
        plot_curves.collect_ledger(ledger, "Other-v0", "eval/train_success_rate")
    with pytest.raises(ValueError, match="tag: a ledger holds only"):
        plot_curves.collect_ledger(ledger, "Env-v0", "charts/SPS")
    # with both precisions in a ledger, a curve is an agent in one of them: a rerun is not a seed more
    both = {"env_id": "Env-v0", "runs": [rec("hysac", 1, True, series), rec("hysac", 1, True, series, "fp32")]}
    ledger.write_text(json.dumps(both))
    curves = plot_curves.collect_ledger(ledger, "Env-v0", "eval/train_success_rate")
    assert {k: len(v) for k, v in curves.items()} == {"hysac (bf16)": 1, "hysac (fp32)": 1}


def test_a_ledger_is_written_a_run_per_line_and_read_back_for_its_task_only(tmp_path):
    """benchmarks/common.py's ledger format, shared by learning.py and final_eval.py: what is
    written reads back equal (with this package's version where the book names none), each run is
    one line (a diff names the runs), an absent file is an empty ledger, and another task's file is a
    ValueError naming env_id."""
    import nonprehensile_gym

    version = nonprehensile_gym.__version__
    path = tmp_path / "results" / "learning_Env-v0.json"
    assert read_ledger(path, "Env-v0") == {"env_id": "Env-v0", "runs": []}
    write_ledger(path, {"env_id": "Env-v0", "runs": []})
    assert read_ledger(path, "Env-v0") == {"package_version": version, "env_id": "Env-v0", "runs": []}
    write_ledger(path, {"env_id": "Env-v0", "package_version": "0.1.0", "runs": []})
    assert read_ledger(path, "Env-v0")["package_version"] == "0.1.0"  # a book's own version is kept
    runs = [{"agent": "hysac", "seed": s, "eval_success": [[5000, 0.1 * s]]} for s in (1, 2, 3)]
    book = {"env_id": "Env-v0", "random_policy": {"success": 0.06, "episodes": 100}, "runs": runs}
    write_ledger(path, book)
    assert read_ledger(path, "Env-v0") == {"package_version": version, **book}
    lines = path.read_text().splitlines()
    assert len(lines) == 1 + len(runs) + 1 and all(json.loads(x.rstrip(","))["seed"] == s
                                                    for x, s in zip(lines[1:-1], (1, 2, 3)))  # fmt: skip
    with pytest.raises(ValueError, match="env_id: .* is the ledger of 'Env-v0', not 'Other-v0'"):
        read_ledger(path, "Other-v0")


def test_every_train_object_is_evaluated():
    assert learning.eval_episodes("PoseAlignCubePlanar-v0") == 20  # one object: the preset's 20
    assert learning.eval_episodes("PoseAlignPlanar-v0") == 32  # the 32 train objects of procedural44
    assert learning.eval_episodes("PoseAlignCubePlanar-v0", ["--object-set", "procedural44"]) == 32
    assert learning.eval_episodes("PoseAlignPlanar-v0", ["--seed", "1", "--object-set=cube"]) == 20


def test_a_runs_precision_is_read_from_its_hyperparameters_text(tmp_path):
    """read_run's precision: bf16 or fp32 from the |bf16|...| row of the event files' tables (a run
    resumed in the other precision: the last one's, the precision its model was saved in); no bf16
    row is an agent without the option, float32; a folder without the table is a ValueError. Its
    torch_threads: the last table's row, which decides the bits of a run as the precision does."""
    assert learning.precision_of("|param|value|\n|-|-|\n|bf16|False|\n|net|tiny|") == "fp32"
    assert learning.precision_of("|param|value|\n|-|-|\n|bf16|True|") == "bf16"
    assert learning.precision_of("|param|value|\n|-|-|\n|net|tiny|") == "fp32"  # e.g. diffsac
    with pytest.raises(ValueError, match="hyperparameters: bf16 must be True or False, got 'yes'"):
        learning.precision_of("|param|value|\n|-|-|\n|bf16|yes|")
    with pytest.raises(ValueError, match=r"hyperparameters: not an agent's \|param\|value\| table"):
        learning.precision_of("some text")
    import time

    folder = tmp_path / "Env-v0__hysac__1__100"
    write_run(folder, [0.2], bf16=False)
    assert learning.read_run(folder)["precision"] == "fp32"
    assert learning.read_run(folder)["torch_threads"] == 1
    time.sleep(1.1)  # a second event file (names carry the second), as a resumed run writes
    write_run(folder, [0.3], first_step=10000, bf16=True, threads=2)
    assert learning.read_run(folder)["precision"] == "bf16"
    assert learning.read_run(folder)["torch_threads"] == 2  # the count the run ended with
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(tmp_path / "bare")) as writer:
        writer.add_scalar("eval/train_success_rate", 0.5, 5000)
    with pytest.raises(ValueError, match="run: .*bare has no 'hyperparameters' text"):
        learning.read_run(tmp_path / "bare")


def test_markdown_table_rows():
    run = {"agent": "hysac", "seed": 1, "precision": "bf16", "finished": True, "env_steps": 50000, "final_eval_success": 0.95,
           "final_eval_distance_m": 0.022, "wall_time_s": 8316.0, "env_steps_per_s": 6.04, "updates_per_s": 3.5}  # fmt: skip
    running = {**run, "seed": 2, "finished": False, "env_steps": 25000}
    table = learning.markdown_table([run, running, {**run, "seed": 3, "env_steps": None}]).splitlines()
    assert len(table) == 4 and table[1].count("---") == 9
    assert table[2] == "| hysac | 1 | bf16 | 50k | 0.95 | 2.2 cm | 2.31 h | 6.0 | 3.5 |"
    assert table[3].startswith("| hysac | 2 | bf16 | 25k (running) | 0.95 |")
    planar = {**run, "precision": "fp32", "final_unseen_instance_success": 0.5, "final_unseen_category_success": None}
    assert learning.markdown_table([planar]).splitlines()[2] == (
        "| hysac | 1 | fp32 | 50k | 0.95 | 0.50 | - | 2.2 cm | 2.31 h | 6.0 | 3.5 |"
    )


def test_speed_samples_do_not_write_into_runs(tmp_path, monkeypatch):
    """A speed sample trains in a scratch folder: in runs/ it would become the newest folder of its
    (agent, seed), the one that learning.py --collect reads and that decides what is finished."""
    monkeypatch.chdir(tmp_path)
    ups = agent_speed.updates_per_second(hacman, "tiny", 32, 8, False, 4, 1, False, policy_frequency=2)
    assert ups > 0 and not (tmp_path / "runs").exists() and Path.cwd() == tmp_path


def test_agent_loader_imports_the_agent_module_and_names_bad_input():
    """benchmarks/common.py's load_agent: the module ``agents.<name>``, the one ``from agents import``
    gives (one Args class per agent); an unknown agent is a ValueError that lists the agent files of
    agents/ (not the package's __init__), one the caller does not allow a ValueError too."""
    assert load_agent("hysac") is load_agent("hysac") is hysac
    with pytest.raises(ValueError, match=r"agent: 'sac' is not one of \(.*'diff_hysac'.*'hysac'") as bad:
        load_agent("sac")
    assert "__init__" not in str(bad.value) and "'diffsac'" in str(bad.value)
    with pytest.raises(ValueError, match=r"agent: '__init__' is not one of"):
        load_agent("__init__")
    with pytest.raises(ValueError, match=r"is not one of \('hysac',\)"):
        load_agent("hacman", allowed=("hysac",))


def test_agent_summary_reads_the_first_step_at_the_bar_and_the_peak(tmp_path):
    """read_run keeps every evaluation (a step logged again after a resume: the newer file's), and
    the summary names the first step at >= the bar, the earliest peak and the final mean +- std."""
    import time

    folder = tmp_path / "Env-v0__hysac__1__100"
    write_run(folder, [0.2, 0.85, 0.6])
    time.sleep(1.1)  # a second event file (names carry the second), as a resumed run writes
    write_run(folder, [0.7, 0.95, 0.95], first_step=15000)
    record = {"agent": "hysac", "seed": 1, "finished": True, **learning.read_run(folder)}
    assert record["precision"] == "bf16"
    np.testing.assert_allclose(np.array(record["eval_success"]), [[5000, 0.2], [10000, 0.85], [15000, 0.7],
                                                                  [20000, 0.95], [25000, 0.95]], rtol=1e-5)  # fmt: skip
    assert learning.first_step_at(record["eval_success"], 0.8) == 10000
    assert learning.first_step_at(record["eval_success"], 0.99) is None
    other = {**record, "seed": 2, "final_eval_success": 0.75, "eval_success": [[5000, 0.75]]}
    running = {**record, "seed": 3, "finished": False, "eval_success": [[5000, 0.1]]}
    lines = learning.agent_summary([record, other, running], 0.8).splitlines()
    assert lines[0] == "hysac (bf16): final 0.85 +- 0.10 over 2 finished"
    assert lines[1] == "  seed 1: first >= 0.80 at 10k, peak 0.95 at 20k; 0.20 / 0.85 / 0.70 / 0.95 / 0.95"
    assert lines[2].startswith("  seed 2: first >= 0.80 at -, peak 0.75 at 5k;")
    assert lines[3].startswith("  seed 3 (running): first >= 0.80 at -, peak 0.10 at 5k;")


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """tiny_model(name): the saved model of a 90-step tiny run of agent ``name``, trained once per
    module (the tools below only need some trained model, not a good one)."""
    models = {}

    def get(name: str) -> Path:
        if name not in models:
            agent, folder = load_agent(name), tmp_path_factory.mktemp(name)
            cwd = os.getcwd()
            os.chdir(folder)  # train() writes runs/{run_name} into the working folder
            try:
                run_dir = agent.train(small_args(agent, total_timesteps=90, learning_starts=60, save_model=True))["run_dir"]
            finally:
                os.chdir(cwd)
            models[name] = folder / run_dir / f"{name}.cleanrl_model"
        return models[name]

    return get


def test_wilson_interval_known_values_and_bad_input():
    """benchmarks/final_eval.py's 95 % interval: the textbook Wilson values (Brown, Cai and DasGupta
    2001), inside [0, 1] and non-empty at 0 and n successes; bad counts name the argument."""
    for (k, n), (lo, hi) in {
        (9, 10): (0.5958, 0.9821),
        (17, 20): (0.6396, 0.9476),
        (0, 10): (0.0, 0.2775),
        (10, 10): (0.7225, 1.0),
        (100, 200): (0.4314, 0.5686),
    }.items():
        assert final_eval.wilson_interval(k, n) == pytest.approx((lo, hi), abs=1e-4)
    with pytest.raises(ValueError, match="n: need at least one episode"):
        final_eval.wilson_interval(0, 0)
    with pytest.raises(ValueError, match=r"successes: must be in \[0, n=10\], got 11"):
        final_eval.wilson_interval(11, 10)


@pytest.mark.slow
def test_final_eval_is_the_agents_own_eval_only_and_writes_nothing_into_runs(tmp_path, monkeypatch, tiny_model):
    """A saved model evaluated by final_eval.py gives, episode for episode, what the agent's own
    --load-model --eval-only gives, from a scratch folder (no runs/ in the working folder)."""
    agent, model = load_agent("hacman"), tiny_model("hacman")
    monkeypatch.chdir(tmp_path)
    got = final_eval.evaluate_model("hacman", model, episodes=3, threads=1)
    assert not (tmp_path / "runs").exists() and Path.cwd() == tmp_path
    ((_, own),) = agent.train(small_args(agent, load_model=str(model), eval_only=True, eval_episodes=3))["eval"]
    assert list(got) == ["train"] and len(got["train"]["success"]) == 3
    assert got["train"] == {k: own["train"][k] for k in ("success", "distance", "objects")}
    assert got["train"]["objects"] == ["cube"] * 3
    s = final_eval.summarise(got["train"]["success"], got["train"]["distance"])
    assert s["episodes"] == 3 and s["lo"] <= s["success"] <= s["hi"]
    # the stochastic policy: the agent's own --eval-mode stochastic, episode for episode
    got = final_eval.evaluate_model("hacman", model, episodes=3, threads=1, mode="stochastic")
    ((_, own),) = agent.train(small_args(agent, load_model=str(model), eval_only=True, eval_episodes=3,
                                         eval_mode="stochastic"))["eval"]  # fmt: skip
    assert got["train"] == {k: own["train"][k] for k in ("success", "distance", "objects")}


def test_plot_curves_prints_the_right_end_over_the_seeds_there_and_writes_the_png(tmp_path, monkeypatch, capsys):
    """scripts/plot_curves.py end to end on two seeds, one still running: the printed right end of
    the band counts only the seed that got there, and the PNG is written."""
    write_run(tmp_path / "Env-v0__hysac__1__100", [0.5, 0.6, 0.7])
    write_run(tmp_path / "Env-v0__hysac__2__100", [0.3])
    out = tmp_path / "curves.png"
    monkeypatch.setattr("sys.argv", ["plot_curves.py", str(tmp_path), "--env-id", "Env-v0", "--out", str(out)])
    plot_curves.main()
    printed = capsys.readouterr().out
    assert "hysac: 2 seeds; at the plot's right end (15000 env steps, 1 seed there) 0.70 [0.70, 0.70]" in printed
    assert out.is_file() and out.stat().st_size > 1000


@pytest.mark.slow
def test_final_eval_records_its_episodes_and_pools_a_seed_whose_folder_is_gone(
    tmp_path, monkeypatch, capsys, tiny_model
):
    """final_eval.py merges each evaluation into its ledger; run again after the run folder is gone,
    it pools that seed from the recorded episodes, to the same figures, and says so."""
    import shutil

    for module in (final_eval, learning):
        monkeypatch.setattr(module, "ROOT", tmp_path)
    folder = tmp_path / "runs" / "PoseAlignCubePlanar-v0__hacman__1__100"
    folder.mkdir(parents=True)
    shutil.copy(tiny_model("hacman"), folder / "hacman.cleanrl_model")
    argv = ["final_eval.py", "--agents", "hacman", "--seeds", "1", "2", "--episodes", "2"]
    monkeypatch.setattr("sys.argv", argv)
    final_eval.main()
    first = capsys.readouterr().out
    ledger = json.loads(final_eval.ledger_path("PoseAlignCubePlanar-v0").read_text())
    ((run,),) = [ledger["runs"]]
    assert (run["agent"], run["seed"], run["precision"], run["episodes"]) == ("hacman", 1, "fp32", 2)  # Args' bf16
    assert len(run["splits"]["train"]["success"]) == 2
    assert "left out: hacman 2" in first
    shutil.rmtree(tmp_path / "runs")
    final_eval.main()
    again = capsys.readouterr().out
    assert "hacman seed 1 (fp32): from the ledger (PoseAlignCubePlanar-v0__hacman__1__100)" in again
    table = [line for line in first.splitlines() if line.startswith("| hacman |")]
    assert table and table == [line for line in again.splitlines() if line.startswith("| hacman |")]
    other = {**run, "episodes": 3}
    assert [r["episodes"] for r in final_eval.merge_runs([other], ledger["runs"])] == [2, 3]
    assert final_eval.merge_runs([run], [{**run, "run": "new"}])[0]["run"] == "new"


def test_final_eval_category_rates_pool_seeds_per_category():
    """An object's category is its name without the instance number; seeds pool per agent."""
    runs = [
        {"agent": "hacman", "precision": "bf16", "splits": {"train": {"success": [1.0, 0.0, 1.0], "objects": ["mug_00", "mug_01", "bowl_00"]}}},
        {"agent": "hacman", "precision": "bf16", "splits": {"train": {"success": [0.0], "objects": ["bowl_00"]}}},
        {"agent": "hacman", "precision": "fp32", "splits": {"train": {"success": [1.0], "objects": ["bowl_00"]}}},
    ]  # fmt: skip
    assert final_eval.category_rates(runs, ["train"]) == {
        "hacman (bf16)": {"train": {"bowl": (0.5, 2), "mug": (0.5, 2)}},
        "hacman (fp32)": {"train": {"bowl": (1.0, 1)}},
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hacman", "hysac"])  # a critic's location and an actor's
def test_a_recorded_trained_episode_is_the_agents_own_evaluation_episode(
    name, tmp_path, monkeypatch, gl_available, tiny_model
):
    """scripts/record_episode.py --policy MODEL: seed 100000 and the object give the agent's own first
    evaluation episode (its final distance to the bit), on the env arguments the model was trained with."""
    agent, model = load_agent(name), tiny_model(name)
    monkeypatch.chdir(tmp_path)
    ((_, own),) = agent.train(small_args(agent, load_model=str(model), eval_only=True, eval_episodes=1))["eval"]
    policy, env_id, kwargs = record_episode.trained_policy(model)
    assert env_id == "PoseAlignCubePlanar-v0" and kwargs["num_points"] == 64
    frames, info = record_episode.record(env_id, policy, 100_000, 5.0, (24, 32), "cube", **kwargs)
    assert info["distance"] == own["train"]["distance"][0] and float(info["is_success"]) == own["train"]["success"][0]
    assert len(frames) > 2 and frames[0].shape == (24, 32, 3)
    with pytest.raises(ValueError, match="policy: unknown 'greedy'"):
        record_episode.record(env_id, "greedy", 0, 5.0, (24, 32))


@pytest.mark.slow
def test_face_angle_and_a_replay_that_is_the_agents_own_evaluation(tmp_path, monkeypatch, tiny_model):
    """experiments/face_changes.py: the angle between up directions in the object frame (0 for the
    goal's own pose, 90 deg for a quarter turn about x, 180 upside down, not changed by a turn about
    the vertical); its replay of evaluation episodes has the agent's own successes and distances."""
    goal = [0.1, 0.0, 0.02, 1.0, 0.0, 0.0, 0.0]
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)  # half angles of quarter turns
    assert face.face_angle(goal, goal) == pytest.approx(0.0, abs=1e-6)
    assert face.face_angle([0, 0, 0, c, s, 0, 0], goal) == pytest.approx(90.0)
    assert face.face_angle([0, 0, 0, 0, 1, 0, 0], goal) == pytest.approx(180.0)
    assert face.face_angle([0.3, 0.2, 0.02, c, 0, 0, s], goal) == pytest.approx(0.0, abs=1e-6)  # about z
    # a miss split in two: 5 cm (3-4-5) and a quarter turn about z; a quarter turn about x is 90 deg too
    assert face.miss_parts([0.13, 0.04, 0.02, c, 0, 0, s], goal) == pytest.approx((0.05, 90.0))
    assert face.miss_parts([0.1, 0.0, 0.02, c, s, 0, 0], goal) == pytest.approx((0.0, 90.0))
    assert face.miss_parts([0.1, 0.0, 0.02, -1.0, 0, 0, 0], goal) == pytest.approx((0.0, 0.0), abs=1e-6)  # -q is q
    # a stall: the last 5 pokes brought it less than 5 mm closer (here 4 mm), not 6 mm
    assert face.stalled({"distances": [0.2, 0.1, 0.09, 0.08, 0.07, 0.064, 0.063, 0.062, 0.061, 0.06, 0.06]})
    assert not face.stalled({"distances": [0.2, 0.1, 0.09, 0.08, 0.07, 0.066, 0.063, 0.062, 0.061, 0.06, 0.06]})
    assert face.invalid_share([{"invalid": ["", "pre-contact pose in collision"]}, {"invalid": ["", ""]}]) == 0.25
    agent, model = load_agent("hacman"), tiny_model("hacman")
    monkeypatch.chdir(tmp_path)
    ((_, own),) = agent.train(small_args(agent, load_model=str(model), eval_only=True, eval_episodes=3))["eval"]
    eps = face.replay(model, "train", 3)
    assert [e["success"] for e in eps] == [bool(x) for x in own["train"]["success"]]
    assert [e["distance"] for e in eps] == own["train"]["distance"]
    assert all(e["distances"][-1] == e["distance"] and len(e["distances"]) == len(e["angles"]) == len(e["invalid"])
               for e in eps)  # fmt: skip
    assert all(len(e["angles"]) >= 1 and face.classify(e) in ("success", "off_face", "on_face") for e in eps)
    with pytest.raises(ValueError, match=r"objects: \['mug_00'\] not in the 'train' split"):
        face.replay(model, "train", 3, ["mug_00"])


def test_machine_names_the_cpu_kind_and_cores():
    """A ledger record's machine: the CPU's model name, with its family and model numbers on
    Linux (two EPYC kinds share the name 'AMD EPYC' and take different precisions), and the
    logical cores."""
    here = learning.machine()
    assert here.endswith(f" x {os.cpu_count()}")
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file() and "cpu family" in cpuinfo.read_text():
        first = cpuinfo.read_text().split("\n\n")[0]
        rows = {k.strip(): v.strip() for k, _, v in (line.partition(":") for line in first.splitlines())}
        assert here == f"{rows['model name']} (family {rows['cpu family']}, model {rows['model']}) x {os.cpu_count()}"


def test_an_agent_has_one_colour_in_every_plot():
    """The curves' colours follow the agent, not the order of the agents a plot happens to hold."""
    assert plot_curves.colour("hacman") == "C0" and plot_curves.colour("con_hysac") == "C3"
    every = [plot_curves.colour(n) for n in sorted(plot_curves.AGENT_SCRIPTS)]
    assert len(set(every)) == len(every) and "diff_hysac" in plot_curves.AGENT_SCRIPTS
