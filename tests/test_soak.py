"""The soak benchmark's watchers can see what they count: a teleport while touching is
counted, and a short soak writes a ledger whose totals add up."""

from __future__ import annotations

import json

import numpy as np

from benchmarks import soak
from nonprehensile_gym.arena import BIN_CENTER
from nonprehensile_gym.config import TaskConfig
from nonprehensile_gym.task import PoseAlignTask


def _pressed_task() -> PoseAlignTask:
    """The cube resting at the bin centre with the finger pressed on its top for 0.1 s."""
    task = PoseAlignTask(TaskConfig(object_set="cube", split="all"))
    pose = task.objects["cube"].stable_poses[0]
    initial = np.array([*BIN_CENTER[:2], BIN_CENTER[2] + pose.height + 0.001, *pose.quat])
    task.reset(np.random.default_rng(0), options={"scale": 1.0, "initial_pose": initial})
    physics = task.physics
    top = physics.object_position() + np.array([0.0, 0.0, pose.height + 0.01])
    physics.teleport_gripper(top)  # above the cube, touching nothing
    physics.set_tcp_target(top - np.array([0.0, 0.0, 0.03]))
    physics.simulate(50)
    assert physics.fingers_touch_object()
    return task


def test_a_teleport_while_touching_is_counted_and_a_free_one_is_not():
    task = _pressed_task()
    physics = task.physics
    watch = soak._TeleportWatch(physics)
    try:
        physics.park_gripper()  # teleported away while pressing: counted
        assert watch.count == 1
        physics.teleport_gripper(physics.object_position() + np.array([0.0, 0.0, 0.2]))  # from free space
        assert watch.count == 1
    finally:
        del physics.teleport_gripper


def test_a_short_soak_writes_a_ledger_that_adds_up(tmp_path):
    path = tmp_path / "soak.json"
    code = soak.main(["--object-sets", "cube", "--random-episodes", "1", "--pusher-episodes", "1",
                      "--scales", "0.8", "--json", str(path)])  # fmt: skip
    assert code == 0
    book = json.loads(path.read_text())
    assert book["package_version"]
    cells = book["cells"]
    assert [(c["object"], c["scale"], c["family"]) for c in cells] == [("cube", 0.8, "random"), ("cube", 0.8, "pusher")]
    assert all(c["episodes"] == 1 and 1 <= c["pokes"] <= soak.MAX_POKES for c in cells)
    assert sum(c["diverged"] for c in cells) == 0 and sum(c["teleported"] for c in cells) == 0
    total = book["runs"][-1]
    assert total["set / family"] == "all" and total["episodes"] == "2"
    assert total["pokes"] == f"{sum(c['pokes'] for c in cells):,}"
