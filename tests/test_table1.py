"""The Table 1 protocol (benchmarks/table1.py) and its launchers (benchmarks/launchers.py): one fixed,
seeded set of episodes per split for every row; the CPU budget is learning.py's runs, so it continues
them; the summary and the report from a ledger (and the results page's section); the smoke budget
end to end through the local pool and through Ray, where a run whose process is killed after its
first checkpoint is retried from it and ends with the uninterrupted run's final weights.

Everything writes into temporary runs/ and ledger folders, never the project's."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks import launchers, learning, table1
from benchmarks.common import ROOT, read_ledger, write_ledger
from benchmarks.final_eval import wilson_interval
from benchmarks.pipeline.evaluations import LEDGER_ONLY_NOTE, evaluation_code, training_jobs
from benchmarks.pipeline.ledger import ledger_lock, merge_into, update_ledger
from benchmarks.pipeline.protocol import (
    ENV_ID,
    PAPER,
    SPLITS,
    digest,
    file_digest,
    object_set_of,
    protocol_episodes,
)
from benchmarks.pipeline.references import compare_episodes, reference_code, split_episodes
from benchmarks.pipeline.report import markdown
from benchmarks.pipeline.summary import summarise
from nonprehensile_rl.evaluation import COUPLED_STREAMS

NAMES = {"train": ["a_00", "a_01", "b_00"], "unseen_instance": ["a_02"], "unseen_category": ["c_00", "c_01"]}


def test_the_protocol_takes_every_object_in_turn_with_seeds_of_split_object_and_repeat():
    episodes = protocol_episodes(NAMES, 5)
    assert list(episodes) == ["train", "unseen_instance", "unseen_category"]
    assert [name for name, _ in episodes["train"]] == ["a_00", "a_01", "b_00", "a_00", "a_01"]
    # episode 4 of train: object 1 (a_01), repeat 1; split index 0
    assert episodes["train"][4][1] == int(np.random.SeedSequence([0, 1, 1]).generate_state(1)[0])
    assert episodes["unseen_category"][3][1] == int(np.random.SeedSequence([2, 1, 1]).generate_state(1)[0])
    seeds = [seed for rows in episodes.values() for _, seed in rows]
    assert len(set(seeds)) == len(seeds)  # no two episodes share a reset seed
    # a shorter protocol is a prefix of a longer one, and the same call gives the same episodes
    assert {s: rows[:2] for s, rows in episodes.items()} == protocol_episodes(NAMES, 2)
    assert digest(episodes) == digest(protocol_episodes(NAMES, 5))
    assert digest(episodes) != digest(protocol_episodes(NAMES, 4))
    with pytest.raises(ValueError, match="episodes"):
        protocol_episodes(NAMES, 0)


def test_the_protocol_file_is_what_the_agents_eval_protocol_reads(tmp_path):
    from nonprehensile_gym.objects import load_object_set
    from nonprehensile_rl.evaluation import read_protocol

    objects = load_object_set("procedural44")
    episodes = protocol_episodes({s: objects.names(s) for s in SPLITS}, 200)
    assert {s: len(v) for s, v in episodes.items()} == {"train": 200, "unseen_instance": 200, "unseen_category": 200}
    assert {n for n, _ in episodes["unseen_category"]} == set(objects.names("unseen_category"))
    path = tmp_path / "protocol.json"
    path.write_text(json.dumps({"episodes": episodes}))
    assert read_protocol(path) == {s: [tuple(e) for e in v] for s, v in episodes.items()}


def test_an_episodes_start_and_goal_are_its_seeds_whatever_the_points():
    """The protocol's face-change column is a property of the episode: the pusher's resets (with
    normals, the budget's points) give the starts and goals the agents' evaluation envs give."""
    import gymnasium as gym

    import nonprehensile_gym  # noqa: F401

    poses = []
    for kw in ({"num_points": 32, "camera_resolution": 64}, {"num_points": 200, "include_normals": True}):
        env = gym.make("PoseAlign6D-v0", split="unseen_category", **kw)
        _, info = env.reset(seed=12345, options={"object": "tape_00"})
        poses.append(np.r_[info["object_pose"], info["goal_pose"]])
        env.close()
    np.testing.assert_array_equal(poses[0], poses[1])


def _fake_runs(tmp_path: Path) -> Path:
    """runs/ with hacman seed 1 killed after a checkpoint and hysac seed 1 finished."""
    runs = tmp_path / "runs"
    (runs / "PoseAlign6D-v0__hacman__1__100").mkdir(parents=True)
    (runs / "PoseAlign6D-v0__hacman__1__100" / "checkpoint.pt").write_bytes(b"x")
    (runs / "PoseAlign6D-v0__hysac__1__90").mkdir()
    (runs / "PoseAlign6D-v0__hysac__1__90" / "hysac.cleanrl_model").write_bytes(b"model")
    return runs


def _readable(run: Path) -> None:
    """Give a fake run folder the event file an agent writes (hyperparameters table, one evaluation)."""
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(run)) as writer:
        writer.add_text("hyperparameters", "|param|value|\n|-|-|\n|seed|1|\n|bf16|False|\n|torch_threads|1|")
        writer.add_scalar("eval/train_success_rate", 0.5, 50000)


def test_the_cpu_budget_runs_are_learning_pys_and_continue_them(tmp_path):
    """table1 --budget cpu builds exactly the jobs of `learning.py --agents hacman hysac --seeds 1
    --env-id PoseAlign6D-v0 --jobs 2 --checkpoint-every 2500` (preset cpu): the same run folders,
    flags and logs, so that either command continues the other's runs."""
    runs = _fake_runs(tmp_path)
    mine = training_jobs("cpu", ["hacman", "hysac"], [1], runs_dir=runs)
    assert mine == learning.train_jobs(["hacman", "hysac"], [1], "PoseAlign6D-v0", "cpu", 2500, runs_dir=runs)
    hacman, hysac = mine
    assert hacman.command() == [
        sys.executable, str(ROOT / "agents" / "hacman.py"), "--preset", "cpu", "--seed", "1", "--env-id",
        "PoseAlign6D-v0", "--checkpoint-every", "2500", "--save-model", "--eval-episodes", "32",
        "--resume", str(runs / "PoseAlign6D-v0__hacman__1__100" / "checkpoint.pt")]  # fmt: skip
    assert hacman.cwd == tmp_path and hacman.log == runs / "learning_PoseAlign6D-v0_hacman_1.log"
    assert hysac.command() is None and hysac.skip_note() == "PoseAlign6D-v0__hysac__1__90: finished, skipped"
    with pytest.raises(ValueError, match="budget"):
        training_jobs("gpu", ["hacman"], [1])


def test_the_dry_run_prints_the_commands_and_writes_nothing(tmp_path):
    runs = _fake_runs(tmp_path)
    _readable(runs / "PoseAlign6D-v0__hysac__1__90")
    before = sorted(p for p in tmp_path.rglob("*"))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        table1.main(["--budget", "cpu", "--agents", "hacman", "hysac", "--seeds", "1", "--runs-dir", str(runs),
                     "--ledger-dir", str(tmp_path / "ledger"), "--dry-run"])  # fmt: skip
    text = out.getvalue()
    assert f"--eval-episodes 32 --resume {runs}/PoseAlign6D-v0__hacman__1__100/checkpoint.pt" in text
    assert "PoseAlign6D-v0__hysac__1__90: finished, skipped" in text
    assert f"--eval-only --eval-protocol {runs}/table1_cpu/protocol_200.json --eval-out" in text
    assert "scripted planar pusher: 600 episodes, 0 cached in the ledger, 600 to run" in text
    assert "nothing launched, nothing written" in text
    assert sorted(p for p in tmp_path.rglob("*")) == before


def test_the_dry_run_plans_what_the_run_would_do_with_the_ledger(tmp_path):
    """The dry run's evaluations are the real run's plan (``plan_evaluations``): an evaluation that the
    ledger holds for this model and protocol, made by this package version and code, is reused, the
    others listed, and --reevaluate lists every one again, marked as compared with the ledger's."""
    runs = _fake_runs(tmp_path)
    argv = ["--budget", "cpu", "--agents", "hacman", "hysac", "--seeds", "1", "--runs-dir", str(runs),
            "--ledger-dir", str(tmp_path / "ledger"), "--episodes", "2", "--planner-episodes", "0"]  # fmt: skip

    def dry(*more):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            table1.main([*argv, *more, "--dry-run"])
        return out.getvalue()

    assert "hysac seed 1: its folder holds no readable record, not evaluated" in dry()
    _readable(runs / "PoseAlign6D-v0__hysac__1__90")
    text = dry()
    assert "hacman seed 1: after its run finishes" in text
    for mode in ("deterministic", "stochastic"):
        assert f"--eval-mode {mode}" in text and f"eval_hysac_1_{mode}_" in text
    protocol = protocol_episodes({s: learning_names(s) for s in SPLITS}, 2)
    splits = {s: {"objects": [r[0] for r in rows], "seeds": [r[1] for r in rows], "success": [0.0] * len(rows),
                  "distance": [0.1] * len(rows)} for s, rows in protocol.items()}  # fmt: skip
    record = {"agent": "hysac", "seed": 1, "precision": "fp32", "finished": True, "splits": splits,
              "model_sha256": file_digest(runs / "PoseAlign6D-v0__hysac__1__90" / "hysac.cleanrl_model"),
              "protocol_sha256": digest(protocol), "evaluation_code": evaluation_code("hysac")}  # fmt: skip
    elsewhere = {**record, "agent": "hacman", "seed": 2, "model_sha256": "0" * 12}  # trained on another machine
    (tmp_path / "ledger").mkdir()
    ledger = tmp_path / "ledger" / "table1_cpu.json"
    # the same model on the same protocol, evaluated by another package version, other code or under the
    # coupled policy streams: evaluated again, saying why
    for field, value in (("package_version", "0.1.0"), ("code_sha256", "0" * 12), ("policy_streams", COUPLED_STREAMS)):
        made = {**record["evaluation_code"], field: value}
        ledger.write_text(json.dumps({"env_id": ENV_ID, "runs": [{**record, "evaluation_code": made}]}))
        text = dry()
        assert "--eval-mode deterministic" in text and "reused" not in text
        assert f"hysac seed 1: the ledger's evaluations of this model were made by package {made['package_version']}, " \
               f"code {made['code_sha256']}, policy streams {made['policy_streams']}, not by this code" in text
    ledger.write_text(json.dumps({"env_id": ENV_ID, "runs": [record, elsewhere]}))
    text = dry("--seeds", "1", "2")
    assert f"PoseAlign6D-v0 hacman seed 2: {LEDGER_ONLY_NOTE}" in text  # its seed is not trained again
    assert "hacman seed 2: the ledger's evaluations (its model is not here)" in text
    assert f"PoseAlign6D-v0 hysac seed 2: $ {sys.executable} {ROOT}/agents/hysac.py" in text
    assert "hysac seed 1: the deterministic evaluation of this model on this protocol is in the ledger, reused" in text
    assert "--eval-mode deterministic" not in text and "--eval-mode stochastic" in text
    text = dry("--reevaluate", "learned", "scripted_pusher")
    assert "--eval-mode deterministic" in text and "reused" not in text
    assert "(again: compared with the ledger's)" in text.split("--eval-mode deterministic")[1].splitlines()[0]
    assert "scripted planar pusher: 6 episodes, 0 cached in the ledger, 6 to run" in text


def test_the_dry_run_estimates_the_time_of_what_it_would_run(tmp_path):
    """Training at the ledger's finished runs' median wall time, evaluation episodes at the pusher's
    recorded episode time, reference episodes at theirs, shared by --jobs; what the ledger has no
    time for is named."""
    runs = _fake_runs(tmp_path)
    (tmp_path / "ledger").mkdir()
    ledger = tmp_path / "ledger" / "table1_cpu.json"
    argv = ["--budget", "cpu", "--agents", "hacman", "--seeds", "1", "--runs-dir", str(runs), "--jobs", "1",
            "--ledger-dir", str(tmp_path / "ledger"), "--episodes", "2", "--planner-episodes", "0", "--dry-run"]  # fmt: skip

    def dry(book: dict) -> str:
        ledger.write_text(json.dumps({"env_id": ENV_ID, **book}))
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            table1.main(argv)
        return out.getvalue()

    text = dry({"runs": []})
    assert "not estimated (no timed record in the ledger): PoseAlign6D-v0 hacman seed 1, scripted planar pusher" in text
    timed = [{"agent": "hacman", "seed": s, "precision": "fp32", "finished": True, "wall_time_s": 3600.0 * h}
             for s, h in ((7, 1.0), (8, 2.0), (9, 4.0))]  # fmt: skip
    pusher = {"config": {}, "splits": {"train": {"objects": [], "seeds": [], "wall_s": [30.0, 90.0]}}}
    text = dry({"runs": timed, "references": {"scripted_pusher": pusher}})
    assert "about 2.0 h (the ledger's finished runs of hacman: 1.0-4.0 h), then its evaluations" in text
    # 2 h + 2 evaluations x 6 episodes x 60 s + 6 pusher episodes x 60 s = 2.3 h
    assert "estimated time: about 2.3 h with --jobs 1 (2.3 h of work)\n" in text


def test_a_reference_row_is_reused_only_under_the_package_version_code_and_streams_that_made_it(tmp_path, monkeypatch):
    """The pusher's cached episodes count only where the ledger's row was made with this configuration,
    package version, code digest of nonprehensile_gym and policy-stream rule; a row of this package's
    physics is run again under the next version's, and the dry run says why."""
    runs = _fake_runs(tmp_path)
    argv = ["--budget", "cpu", "--agents", "hacman", "--seeds", "1", "--runs-dir", str(runs), "--no-train",
            "--ledger-dir", str(tmp_path / "ledger"), "--episodes", "2", "--planner-episodes", "0", "--dry-run"]  # fmt: skip
    protocol = protocol_episodes({s: learning_names(s) for s in SPLITS}, 2)
    config = {"env_id": ENV_ID, "object_set": "procedural44", "num_points": 200, "camera_resolution": 128,
              **reference_code(), "protocol_sha256": digest(protocol)}  # fmt: skip
    assert set(reference_code()) == {"package_version", "code_sha256", "policy_streams"}
    splits = {s: {"objects": [r[0] for r in rows], "seeds": [r[1] for r in rows], "success": [0.0] * len(rows),
                  "distance": [0.1] * len(rows)} for s, rows in protocol.items()}  # fmt: skip
    (tmp_path / "ledger").mkdir()

    def dry(**changed):
        row = {"config": {**config, **changed}, "splits": splits}
        (tmp_path / "ledger" / "table1_cpu.json").write_text(
            json.dumps({"env_id": ENV_ID, "references": {"scripted_pusher": row}, "runs": []}))
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            table1.main(argv)
        return next(line for line in out.getvalue().splitlines() if line.startswith("scripted planar pusher"))

    assert dry() == "scripted planar pusher: 6 episodes, 6 cached in the ledger, 0 to run"
    version = reference_code()["package_version"]
    assert dry(package_version="0.1.0") == ("scripted planar pusher: 6 episodes, 0 cached in the ledger, 6 to run (the "
                                            f"ledger's were made under another package_version 0.1.0 -> {version}: "
                                            "not reused)")  # fmt: skip
    assert "0 cached" in dry(code_sha256="0" * 12) and "code_sha256 000000000000 ->" in dry(code_sha256="0" * 12)
    assert "policy_streams (not recorded) ->" in dry(policy_streams=None)
    # after a physics change the package version moves, whatever the code digest says
    import benchmarks.common

    monkeypatch.setattr(benchmarks.common, "package_version", lambda: "99.0.0")
    assert f"package_version {version} -> 99.0.0" in dry()


def learning_names(split: str) -> list[str]:
    from nonprehensile_gym.objects import load_object_set

    return load_object_set(object_set_of([])).names(split)


def test_bad_arguments_are_named_with_their_allowed_values(tmp_path, capsys):
    for argv, message in ((["--budget", "gpu"], "invalid choice: 'gpu'"),
                          (["--runs-dir", str(tmp_path / "elsewhere")], "--runs-dir must be a folder named runs"),
                          (["--episodes", "0"], "--episodes must be >= 1"),
                          (["--planner-episodes", "-1"], "--planner-episodes must be >= 0"),
                          (["--jobs", "0"], "--jobs must be >= 1"),
                          (["--gpus-per-run", "1"], "need --launcher ray")):  # fmt: skip
        with pytest.raises(SystemExit):
            table1.main([*argv, "--dry-run"])
        assert message in capsys.readouterr().err, argv
    with pytest.raises(ValueError, match="launcher"):
        launchers.launch([], "slurm")


def test_the_help_documents_the_protocol(capsys):
    with pytest.raises(SystemExit):
        table1.main(["--help"])
    text = capsys.readouterr().out
    for phrase in ("SeedSequence", "--eval-protocol P --eval-out O", "--planner-episodes", "Wilson 95 %",
                   "200k env steps", "--budget"):  # fmt: skip
        assert phrase in text, phrase


def _book() -> dict:
    """A Table 1 ledger of two seeds of HACMan and a pusher, on 4 unseen-category and 2 train episodes."""
    episodes = {"unseen_category": [["c_00", 1, "cup", True, 90.0], ["c_01", 2, "cup", False, 5.0],
                                    ["d_00", 3, "dish", True, 120.0], ["c_00", 4, "cup", False, 10.0]],
                "train": [["a_00", 5, "apple", False, 0.0], ["a_01", 6, "apple", True, 60.0]]}  # fmt: skip
    def split(rows, success, distance, **more):
        return {"objects": [r[0] for r in rows], "seeds": [r[1] for r in rows], "success": success,
                "distance": distance, **more}  # fmt: skip
    uc, tr = episodes["unseen_category"], episodes["train"]
    runs = [
        {"agent": "hacman", "seed": 1, "precision": "fp32", "finished": True, "env_steps": 50_000, "protocol_sha256": "abc",
         "eval_success": [[5000, 0.1], [50000, 0.5]],
         "splits": {"unseen_category": split(uc, [1, 1, 0, 1], [0.01, 0.02, 0.05, 0.02], final_tilt_deg=[0, 5, 30, 2]),
                    "train": split(tr, [1, 0], [0.01, 0.2], final_tilt_deg=[0, 90])}},
        {"agent": "hacman", "seed": 2, "precision": "fp32", "finished": True, "env_steps": 50_000, "protocol_sha256": "abc",
         "eval_success": [[5000, 0.0], [50000, 0.25]],
         "splits": {"unseen_category": split(uc, [0, 1, 0, 1], [0.3, 0.02, 0.1, 0.01], final_tilt_deg=[3, 0, 120, 1]),
                    "train": split(tr, [1, 1], [0.01, 0.02], final_tilt_deg=[0, 2])}},
    ]  # fmt: skip
    pusher = {"config": {}, "episodes_run": {"unseen_category": 4, "train": 2},
              "splits": {"unseen_category": split(uc, [0, 1, 0, 0], [0.2, 0.01, 0.3, 0.04], pokes=[10, 2, 10, 10],
                                                  invalid_pokes=[1, 0, 5, 0]),
                         "train": split(tr, [1, 0], [0.02, 0.09], pokes=[3, 10], invalid_pokes=[0, 2])}}  # fmt: skip
    book = {"env_id": "PoseAlign6D-v0", "kind": "table1", "budget": "cpu", "budget_text": "the cpu budget",
            "command": "python benchmarks/table1.py --budget cpu", "machine": "m",
            "protocol": {"episodes_per_split": 4, "sha256": "abc", "rule": "r"}, "paper": PAPER,
            "episodes": episodes, "references": {"scripted_pusher": pusher}, "runs": runs}  # fmt: skip
    book["summary"] = summarise(book)
    return book


def test_the_summary_pools_seeds_and_splits_face_changes_categories_and_failures():
    hacman, pusher = _book()["summary"]["rows"]
    assert (hacman["label"], hacman["seeds"], pusher["label"]) == ("HACMan", [1, 2], "scripted planar pusher")
    uc = hacman["splits"]["unseen_category"]
    lo, hi = wilson_interval(5, 8)
    assert (uc["k"], uc["n"], uc["rate"]) == (5, 8, 0.625) and (uc["lo"], uc["hi"]) == (round(lo, 4), round(hi, 4))
    assert uc["distance_cm"] == round(100 * np.mean([0.01, 0.02, 0.05, 0.02, 0.3, 0.02, 0.1, 0.01]), 2)
    # face change: episodes 1 and 3 of unseen category (seeds 1 and 3), train's second
    assert hacman["face"]["unseen_category"] == {"change": [1, 4], "same": [4, 4]}
    assert hacman["face"]["train"] == {"change": [1, 2], "same": [2, 2]}
    assert hacman["categories"]["unseen_category"] == {"cup": [5, 6], "dish": [0, 2]}
    # failures: 0.05, 0.3, 0.1 (unseen category), 0.2 (train); near misses < 6 cm: one
    f = hacman["failures"]
    assert (f["n"], f["near_miss"], f["needs_face_change"], f["invalid_poke_share"]) == (4, 1, 4, None)
    # left on the goal's face (final tilt <= 45 deg): seed 1's 30 deg and seed 2's 3 deg, not 90 or 120 deg
    assert f["on_goal_face"] == 2 and pusher["failures"]["on_goal_face"] is None  # the pusher's lack the field
    assert f["median_cm"] == round(100 * float(np.median([0.05, 0.3, 0.1, 0.2])), 2)
    book = _book()  # seed 2 from before the final face was recorded: seed 1's failures only (30, 90 deg)
    for split in book["runs"][1]["splits"].values():
        del split["final_tilt_deg"]
    book["summary"] = summarise(book)
    f2 = book["summary"]["rows"][0]["failures"]
    assert (f2["on_goal_face"], f2["on_goal_face_of"], f2["n"]) == (1, 2, 4) and f["on_goal_face_of"] is None
    assert "| HACMan | 4 | 15.0 [8.8, 22.5] | 1 | 4 | 1 of 2 |" in "\n".join(markdown(book))
    assert hacman["per_seed"]["2"]["train"]["k"] == 2 and hacman["paper"] == PAPER["rows"]["hacman"]
    assert pusher["failures"]["invalid_poke_share"] == round(8 / 45, 4)


def test_a_diverged_episode_is_counted_as_such_and_left_out_of_the_distances():
    book = _book()
    hacman = book["runs"][0]["splits"]
    # seed 1's unseen-category failure (0.05 m) becomes a simulation that launched the object 194 m
    hacman["unseen_category"].update(distance=[0.01, 0.02, 194.0, 0.02],
                                     physics_error=["", "", "object left the bin (position [0.9, 0.0, 194.4] m)", ""])
    hacman["train"]["physics_error"] = ["", ""]
    f = summarise(book)["rows"][0]["failures"]
    assert f["diverged"] is None  # seed 2 does not record it: not counted as zero
    for s in book["runs"][1]["splits"].values():
        s["physics_error"] = [""] * len(s["success"])
    f = summarise(book)["rows"][0]["failures"]
    assert (f["n"], f["diverged"], f["near_miss"], f["needs_face_change"]) == (4, 1, 0, 4)
    assert f["median_cm"] == round(100 * float(np.median([0.3, 0.1, 0.2])), 2)  # not the 194 m
    report = "\n".join(markdown({**book, "summary": summarise(book)}))
    assert "| invalid pokes | diverged |" in report and "not recorded | 1 |" in report
    pusher = next(line for line in report.splitlines() if line.startswith("| scripted planar pusher | 4 |"))
    assert pusher.endswith("| 0.18 | not recorded |")  # its records lack the field


def test_commands_that_write_the_ledger_at_once_keep_each_others_rows(tmp_path):
    """Two commands (say one per agent) read the ledger when they start and write it when they end:
    each merges its rows into the ledger as it is then, so the first one's rows survive the second."""
    book = _book()
    ledger = tmp_path / "table1_cpu.json"
    header = {k: book[k] for k in ("env_id", "kind", "budget", "budget_text", "command", "machine", "protocol", "paper")}
    protocol = {s: [e[:2] for e in rows] for s, rows in book["episodes"].items()}
    first, second = ({("hacman", r["seed"], "fp32"): r} for r in book["runs"])
    write = lambda rows: update_ledger(ledger, "PoseAlign6D-v0", tmp_path / "work",
                                       lambda current: merge_into(current, header, rows, book["references"], protocol, {}))
    write_ledger(ledger, {**header, "episodes": book["episodes"], "runs": []})
    write(first)
    write(second)  # started before the first was written: its own reading of the ledger had neither
    after = read_ledger(ledger, "PoseAlign6D-v0")
    assert [r["seed"] for r in after["runs"]] == [1, 2] and after["summary"]["rows"][0]["seeds"] == [1, 2]
    assert after["episodes"] == book["episodes"]
    with ledger_lock(tmp_path / "work"):  # the lock is exclusive: a second taker waits
        code = ("import fcntl, sys; f = open(sys.argv[1], 'w');"
                "sys.exit(0 if fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB) is None else 1)")
        taken = subprocess.run([sys.executable, "-c", code, str(tmp_path / "work" / "ledger.lock")])
        assert taken.returncode != 0
    assert subprocess.run([sys.executable, "-c", code, str(tmp_path / "work" / "ledger.lock")]).returncode == 0


def test_an_evaluation_again_says_which_episodes_differ(capsys):
    before = split_episodes(_book()["runs"][0]["splits"])
    assert compare_episodes("hacman seed 1", before, dict(before))
    assert "the 6 episodes evaluated again repeat the ledger's" in capsys.readouterr().out
    now = dict(before)
    key = next(iter(now))
    now[key] = {"success": 1 - now[key]["success"], "distance": now[key]["distance"]}
    assert not compare_episodes("hacman seed 1", before, now)
    assert "1 of 6 episodes evaluated again DIFFER" in capsys.readouterr().out


def test_a_row_evaluated_on_another_protocol_is_named_not_pooled():
    book = _book()
    book["runs"][1]["protocol_sha256"] = "older"
    summary = summarise(book)
    assert summary["rows"][0]["seeds"] == [1] and summary["other_protocol"] == ["hacman seed 2 (fp32)"]
    assert "not in the table (run the command again with their seeds): hacman seed 2 (fp32)." in "\n".join(
        markdown({**book, "summary": summary}))


def test_the_report_is_in_the_papers_layout_with_the_papers_numbers_labelled():
    text = "\n".join(markdown(_book()))
    header = next(line for line in text.splitlines() if line.startswith("| method | seeds"))
    assert header == ("| method | seeds | unseen category | train | paper: unseen category | "
                      "paper: unseen instance | package |")  # no unseen instance episodes in this ledger  # fmt: skip
    assert "| HACMan | 1, 2 | 0.62 [0.31, 0.86] (5/8) | 0.75 [0.30, 0.95] (3/4) | 0.80 +- 0.06 | 0.84 +- 0.05 |" in text
    assert "| HACMan | 2 | 0.50 [0.15, 0.85] (2/4) | 1.00 [0.34, 1.00] (2/2) |" in text  # per seed
    assert "200 runs per cell, 200k env steps, PointNet++ on a GPU" in text and "budget `cpu`" in text
    assert "| HACMan | 0.25 (1/4) | 1.00 (4/4) | 0.50 (1/2) | 1.00 (2/2) |" in text  # face change vs same face
    assert "| dish | unseen category | 0.00 (0/2) | 0.00 (0/1) |" in text
    # failures 20, 30, 4 cm (unseen category) and 9 cm (train); invalid pokes 8 of 45
    assert "| scripted planar pusher | 4 | 14.5 [7.8, 22.5] | 1 | 3 | not recorded | 0.18 |" in text
    assert "| HACMan | 4 | 15.0 [8.8, 22.5] | 1 | 4 | 2 | not recorded |" in text


def test_the_results_page_renders_a_table1_ledger_and_nothing_without_one():
    from scripts import results_page

    books = results_page.read_ledgers()
    without = results_page.page({k: v for k, v in books.items() if v.get("kind") != "table1"})
    assert "Table 1" not in without.split("## Headline")[1].split("## Learning")[0]
    assert "## Table 1: 6D goals" not in without
    page = results_page.page({**books, "table1_cpu": _book()})
    assert "## Table 1: 6D goals, the paper's protocol" in page and "Ledger: `table1_cpu.json`." in page
    assert "\n".join(markdown(_book())[4:8]) in page


def test_the_local_launcher_runs_each_job_once_and_reports_its_status(tmp_path):
    ok = launchers.CommandJob("ok", (sys.executable, "-c", "print('hi')"), tmp_path / "ok.log", tmp_path)
    bad = launchers.CommandJob("bad", (sys.executable, "-c", "raise SystemExit(3)"), tmp_path / "bad.log")
    status = launchers.launch([ok, bad], "local", 2, poll_s=0.1)
    assert status == {"ok": 0, "bad": 3} and (tmp_path / "ok.log").read_text() == "hi\n"


def _ray():
    return pytest.importorskip("ray", reason=f"Ray is not installed: {launchers.RAY_INSTALL}")


@pytest.mark.slow
def test_a_ray_task_whose_process_fails_is_retried(tmp_path):
    _ray()
    counter = tmp_path / "attempts"
    code = (f"import pathlib, sys; p = pathlib.Path({str(counter)!r}); n = int(p.read_text()) if p.exists() else 0; "
            "p.write_text(str(n + 1)); sys.exit(0 if n >= 1 else 3)")  # fails at the first attempt only
    flaky = launchers.CommandJob("flaky", (sys.executable, "-c", code), tmp_path / "flaky.log", tmp_path)
    never = launchers.CommandJob("never", (sys.executable, "-c", "raise SystemExit(5)"), tmp_path / "never.log")
    status = launchers.launch([flaky, never], "ray", 2, max_retries=1)
    assert status == {"flaky": 0, "never": -1} and counter.read_text() == "2"


def _smoke(tmp: Path, *options: str) -> list[str]:
    return [sys.executable, str(ROOT / "benchmarks" / "table1.py"), "--budget", "smoke", "--agents", "hacman", "hysac",
            "--seeds", "1", "--runs-dir", str(tmp / "runs"), "--ledger-dir", str(tmp / "ledger"), *options]  # fmt: skip


@pytest.fixture(scope="module")
def local_smoke(tmp_path_factory) -> Path:
    """The smoke budget, two agents, one seed, through the local pool, uninterrupted."""
    tmp = tmp_path_factory.mktemp("local")
    done = subprocess.run(_smoke(tmp, "--launcher", "local"), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return tmp


def _ledger(tmp: Path) -> dict:
    return json.loads((tmp / "ledger" / "table1_smoke.json").read_text())


def _weights(tmp: Path, agent: str) -> dict:
    import torch

    (model,) = (tmp / "runs").glob(f"PoseAlign6D-v0__{agent}__1__*/{agent}.cleanrl_model")
    saved = torch.load(model, map_location="cpu", weights_only=False)
    return {f"{net}.{k}": v for net, state in saved.items() if net != "args" for k, v in state.items()}


@pytest.mark.slow
def test_the_smoke_budget_end_to_end_through_the_local_pool(local_smoke):
    book = _ledger(local_smoke)
    protocol = json.loads((local_smoke / "runs" / "table1_smoke" / "protocol_2.json").read_text())["episodes"]
    assert [(r["agent"], r["seed"], r["finished"]) for r in book["runs"]] == [("hacman", 1, True), ("hysac", 1, True)]
    for row in [*book["runs"], book["references"]["scripted_pusher"]]:
        for split, episodes in protocol.items():  # every row on exactly the protocol's episodes
            assert [list(e) for e in zip(row["splits"][split]["objects"], row["splits"][split]["seeds"])] == episodes
            assert all(0 < d < 1 for d in row["splits"][split]["distance"])
            assert all(0 <= t <= 180 for t in row["splits"][split]["final_tilt_deg"])  # the face it ended on
    assert all(isinstance(r["failures"]["on_goal_face"], int) for r in book["summary"]["rows"])
    planner = book["references"]["oracle_planner"]
    assert planner["episodes_run"] == {"train": 1, "unseen_instance": 1, "unseen_category": 1}
    assert planner["config"]["planner"]["k"] == 4 and planner["config"]["num_points"] == 32
    assert [r["label"] for r in book["summary"]["rows"]] == ["HACMan", "HySAC", "scripted planar pusher",
                                                             "oracle search planner (privileged, upper reference)"]
    assert all(len(v) == 2 and len(v[0]) == 5 for v in book["episodes"].values())
    from nonprehensile_gym.objects import load_object_set

    objects = load_object_set("procedural44")  # the episodes' categories are the object set's
    assert all(cat == objects[name].category for v in book["episodes"].values() for name, _, cat, _, _ in v)
    assert (local_smoke / "table1_smoke.png").is_file()  # the learning curves
    assert not (ROOT / "docs" / "results" / "table1_smoke.json").exists()
    # run again: nothing is trained, evaluated or simulated anew, and the ledger is the same
    done = subprocess.run(_smoke(local_smoke), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "finished, skipped" in done.stdout and "in the ledger, reused" in done.stdout
    assert "episodes to run" not in done.stdout
    assert {k: v for k, v in _ledger(local_smoke).items() if k != "command"} == {
        k: v for k, v in book.items() if k != "command"}


def _agent_pid(run: Path) -> int:
    """The pid that wrote a run's first TensorBoard file (events.out.tfevents.<time>.<host>.<pid>.<n>)."""
    (events,) = run.glob("events.out.tfevents.*")
    return int(events.name.split(".")[-2])


@pytest.mark.slow
def test_a_run_killed_under_ray_is_retried_from_its_checkpoint_to_the_same_weights(local_smoke, tmp_path):
    _ray()
    driver = subprocess.Popen(_smoke(tmp_path, "--launcher", "ray", "--planner-episodes", "0"),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        deadline, checkpoint = time.time() + 300, None
        while checkpoint is None and time.time() < deadline and driver.poll() is None:
            found = list((tmp_path / "runs").glob("PoseAlign6D-v0__hacman__1__*/checkpoint.pt"))
            if found and found[0].stat().st_size > 0:
                size = found[0].stat().st_size
                time.sleep(0.3)  # the checkpoint's write has ended when its size stays
                checkpoint = found[0] if found[0].stat().st_size == size else None
            time.sleep(0.1)
        assert checkpoint is not None, "no checkpoint of hacman seed 1 under Ray"
        pid = _agent_pid(checkpoint.parent)
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        assert str(ROOT / "agents" / "hacman.py").encode() in argv  # the run's agent process, no other
        assert Path(os.readlink(f"/proc/{pid}/cwd")) == tmp_path
        assert not (checkpoint.parent / "hacman.cleanrl_model").exists()  # midway
        os.kill(pid, signal.SIGKILL)
        # the retry, both evaluations and the pusher rows: a few minutes on two idle cores, more on loaded ones
        output, _ = driver.communicate(timeout=1500)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert driver.returncode == 0, output[-4000:]
    run = checkpoint.parent
    log = (tmp_path / "runs" / "learning_PoseAlign6D-v0_hacman_1.log").read_text()
    assert f"resumed {run / 'checkpoint.pt'}" in log  # the retry continued the run
    assert len(list(run.glob("events.out.tfevents.*"))) == 2
    for agent in ("hacman", "hysac"):  # the launcher and the kill change no weight
        killed, plain = _weights(tmp_path, agent), _weights(local_smoke, agent)
        assert killed.keys() == plain.keys()
        assert all(np.array_equal(killed[k].numpy(), plain[k].numpy()) for k in plain), agent
    book, reference = _ledger(tmp_path), _ledger(local_smoke)
    assert [r["splits"] for r in book["runs"]] == [r["splits"] for r in reference["runs"]]
    assert "oracle_planner" not in book["references"]
