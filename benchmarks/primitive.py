"""What random pokes do to the objects: the physics' ability to re-orient them.

For every object of a set (``--object-set procedural44`` or ``housekeep44``; the cube set
with ``--object-set cube``), episodes are started as the environment starts them (random
drop, random scale) and poked ``--pokes`` times per object and family, chaining the pokes
of one episode (``--pokes-per-episode``) so that later pokes meet the object on other faces.
Each poke's contact point is a uniformly random point of the observed object cloud (with its
estimated normal) and its motion is drawn from one of two families:

- ``uniform``: motion uniform in [-1, 1]^3 (what a random policy does);
- ``press-drag``: a point of the upper surface (normal z > 0.3, if the cloud has one), and
  a motion that presses down (z uniform in [-1, -0.3]) while dragging horizontally (a
  uniformly random heading, horizontal magnitude uniform in [0.5, 1]).

Outcome of a valid poke, from the object's state before it and after it settled (the
"up" direction is world +z expressed in the object frame, so it names the resting face):

- ``raise``: the up direction turned by > 20 deg (another face rests on the floor) and the
  centre of mass ended > 3 mm higher (the object was stood up onto a higher face);
- ``topple``: the up direction turned by > 20 deg and the centre of mass ended > 3 mm lower;
- ``roll``: the up direction turned by > 20 deg with the centre of mass within 3 mm (a
  cylinder rolled on its side, or a face of equal height);
- ``slide``: no face change, but moved > 1 cm or turned > 10 deg about the vertical;
- otherwise the poke left the object where it was.

Also per poke: ``touched`` (a finger touched the object), carry events: ``carry push`` (the
object's lowest surface point > 1 cm above the floor while a finger touches it, during the
approach and the pushes), ``propped`` (so held up as the retreat begins) and ``carry
retreat``, the promise (while touched during the retreat, the lowest point is > 1 cm above
the floor and both it and the centre of mass are > 2 mm higher than when the retreat began:
the retreat lifted it; a tumbling object's lowest point rises while its centre falls, which
is no lift), the deepest finger-object and object-bin penetrations
(``PoseAlignPhysics.contact_penetrations``, sampled every physics step) and the
largest linear speed of the object's centre of mass (m/s). A row per category, rates over
the valid pokes (valid and touched over all pokes), maxima over all pokes.

Rates (face change = raise + topple + roll, and each outcome) are percentages of the valid
pokes; carry, stuck (no retreat direction freed the finger, so the gripper was held, not
teleported) and diverged are counts of pokes.

Default run (procedural44, 24 pokes per object and family, 2,112 pokes, 3 per episode,
seed 0): minutes on one core; the cube set with ``--pokes 200`` a fraction of that.

    python benchmarks/primitive.py                         # procedural44
    python benchmarks/primitive.py --object-set cube --pokes 200
    python benchmarks/primitive.py --object-set housekeep44  # skips if not imported
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict

import numpy as np

from nonprehensile_gym.arena import BIN_CENTER
from nonprehensile_gym.config import TaskConfig
from nonprehensile_gym.geometry import FACE_CHANGE_ANGLE, rotation_angle, tilt_angle
from nonprehensile_gym.objects import load_object_set
from nonprehensile_gym.observation import ObservationError
from nonprehensile_gym.primitive import FrameHook
from nonprehensile_gym.task import PoseAlignTask

HEIGHT_CHANGE = 0.003  # m
SLIDE_DISTANCE = 0.01  # m
SLIDE_YAW = np.deg2rad(10.0)
CARRY_HEIGHT = 0.01  # m of the lowest surface point above the floor
RETREAT_LIFT = 0.002  # m above its height as the retreat began: lifted by the retreat
OUTCOMES = ("raise", "topple", "roll", "slide")  # "face change" = the first three


class _Monitor:
    """Per-poke maxima, sampled through the primitive's frame hook."""

    def __init__(self, physics, surface_points: np.ndarray):
        self.physics = physics
        self.points = surface_points[:: max(1, len(surface_points) // 256)]
        self.hook = FrameHook(every=1, callback=self.sample)
        self.reset()

    def reset(self):
        self.touched = False
        self.carry = {"push": False, "retreat": False}
        self.finger_depth = self.floor_depth = self.speed = 0.0
        self.worst_phase = {}  # quantity -> the phase in which its maximum occurred
        self.retreat_start_height = None  # m, lowest surface point above the floor as the retreat began
        self.retreat_start_com = None  # m, centre-of-mass height as the retreat began
        self.propped = False

    def sample(self):
        ph = self.physics
        finger, floor, touching = ph.contact_summary()
        speed = ph.object_speed()
        phase = self.hook.phase
        if finger > self.finger_depth:
            self.finger_depth, self.worst_phase["finger_depth"] = finger, phase
        if floor > self.floor_depth:
            self.floor_depth, self.worst_phase["floor_depth"] = floor, phase
        if speed > self.speed:
            self.speed, self.worst_phase["speed"] = speed, phase
        if touching and phase in ("approach", "push"):
            self.touched = True
        if phase == "retreat" and self.retreat_start_height is None:
            self.retreat_start_height = self.lowest_point()
            self.retreat_start_com = float(ph.object_position()[2])
            self.propped = touching and self.retreat_start_height > CARRY_HEIGHT
        if touching and phase in ("approach", "push") and self.lowest_point() > CARRY_HEIGHT:
            self.carry["push"] = True
        if touching and phase == "retreat":
            lowest = self.lowest_point()
            # lifted, not tumbling: a falling object's lowest point can rise as it turns,
            # so the centre of mass must have risen too
            if (lowest > CARRY_HEIGHT and lowest > self.retreat_start_height + RETREAT_LIFT
                    and ph.object_position()[2] > self.retreat_start_com + RETREAT_LIFT):  # fmt: skip
                self.carry["retreat"] = True

    def lowest_point(self) -> float:
        """Height of the object's lowest surface point above the floor, m."""
        pose = self.physics.object_pose_matrix()
        return float(np.min(self.points @ pose[2, :3] + pose[2, 3])) - BIN_CENTER[2]


def classify(before: tuple[np.ndarray, np.ndarray], after: tuple[np.ndarray, np.ndarray]) -> str:
    """``raise`` / ``topple`` / ``roll`` / ``slide`` / ``none`` (see the module docstring)
    from (position (3,), quaternion (4,)) before and after a poke."""
    (p0, q0), (p1, q1) = before, after
    tilt = tilt_angle(q0, q1)
    dz = p1[2] - p0[2]
    if tilt > FACE_CHANGE_ANGLE:
        return "raise" if dz > HEIGHT_CHANGE else "topple" if dz < -HEIGHT_CHANGE else "roll"
    if np.linalg.norm(p1[:2] - p0[:2]) > SLIDE_DISTANCE or rotation_angle(q0, q1) > SLIDE_YAW:
        return "slide"
    return "none"


def draw_poke(family: str, rng: np.random.Generator, normals: np.ndarray) -> tuple[int, np.ndarray]:
    """(location index, motion (3,)) of one random poke of ``family``, given the observed
    object points' normals (N, 3)."""
    if family == "uniform":
        return int(rng.integers(len(normals))), rng.uniform(-1.0, 1.0, 3)
    if family == "press-drag":
        upper = np.flatnonzero(normals[:, 2] > 0.3)
        i = int(rng.choice(upper)) if len(upper) else int(rng.integers(len(normals)))
        heading = rng.uniform(-np.pi, np.pi)
        horizontal = rng.uniform(0.5, 1.0)
        down = -rng.uniform(0.3, 1.0)
        motion = np.array([horizontal * np.cos(heading), horizontal * np.sin(heading), down])
        return i, motion
    raise ValueError(f"family: unknown {family!r}; valid: uniform, press-drag")


OUTLIER = {"finger_depth": 0.002, "floor_depth": 0.002, "speed": 1.0}
"""Pokes beyond these (m, m, m/s) are listed with ``--outliers``."""


def run(object_set: str, pokes: int, per_episode: int, seed: int, families: list[str],
        only: list[str] | None = None) -> tuple[dict, list]:  # fmt: skip
    objects = load_object_set(object_set)
    rows: dict = defaultdict(lambda: defaultdict(float))
    outliers = []
    for k, name in enumerate(objects.names("all")):
        if only and name not in only:
            continue  # the seeds are per object index, so the others' pokes are unchanged
        asset = objects[name]
        config = TaskConfig(object_set=object_set, split="all", objects=(name,), camera_resolution=64)
        task = PoseAlignTask(config)
        for f, family in enumerate(families):
            rng = np.random.default_rng([seed, k, f])
            row = rows[(asset.category, family)]
            done = 0
            while done < pokes:
                task.reset(rng)
                physics = task.physics
                monitor = _Monitor(physics, task.episode.surface_points)
                for i in range(min(per_episode, pokes - done)):
                    done += 1
                    if i > 0:
                        try:
                            task.get_observation(rng)
                        except ObservationError:  # the cameras see no object point: a new episode
                            break
                    location, motion = draw_poke(family, rng, task.episode.object_normals)
                    before = (physics.object_position(), physics.object_quaternion())
                    monitor.reset()
                    result = task.poke(location, motion, frame_hook=monitor.hook)
                    row["pokes"] += 1
                    if not result.valid:
                        continue
                    row["valid"] += 1
                    row["touched"] += monitor.touched
                    row["stuck"] += result.stuck
                    row["carry_push"] += monitor.carry["push"]
                    row["carry_retreat"] += monitor.carry["retreat"]
                    row["propped"] += monitor.propped
                    if monitor.carry["retreat"]:
                        print(f"  carry in retreat: {name} x{task.episode.scale} {family} poke {done}, lowest point "
                              f"{monitor.retreat_start_height:.3f} m above the floor as the retreat began",
                              file=sys.stderr)  # fmt: skip
                    row["finger_depth"] = max(row["finger_depth"], monitor.finger_depth)
                    row["floor_depth"] = max(row["floor_depth"], monitor.floor_depth)
                    row["speed"] = max(row["speed"], monitor.speed)
                    for key, bound in OUTLIER.items():
                        if getattr(monitor, key) > bound:
                            outliers.append((getattr(monitor, key), key, monitor.worst_phase[key], name,
                                             task.episode.scale, family, done, motion.round(2).tolist()))
                    if result.error is not None:
                        row["errors"] += 1
                        break
                    row[classify(before, (physics.object_position(), physics.object_quaternion()))] += 1
        print(f"  {name}: done", file=sys.stderr, flush=True)
    return rows, outliers


def table(rows: dict, families: list[str]) -> str:
    head = ("| category | family | pokes | valid | touched | face change % | raise % | topple % | roll % | slide % "
            "| carry push | propped | carry retreat | stuck | diverged | max finger-obj pen. mm | max obj-bin pen. mm "
            "| max speed m/s |")  # fmt: skip
    lines = [head, "|" + "---|" * (head.count("|") - 1)]

    def line(cat, fam, r):
        v = max(r["valid"], 1)
        rate = lambda key: f"{100 * r[key] / v:.1f}"  # noqa: E731
        return (f"| {cat} | {fam} | {int(r['pokes'])} | {100 * r['valid'] / max(r['pokes'], 1):.0f} % | "
                f"{100 * r['touched'] / v:.0f} % | {100 * (r['raise'] + r['topple'] + r['roll']) / v:.1f} | "
                f"{rate('raise')} | {rate('topple')} | {rate('roll')} | "
                f"{rate('slide')} | {int(r['carry_push'])} | {int(r['propped'])} | {int(r['carry_retreat'])} | "
                f"{int(r['stuck'])} | "
                f"{int(r['errors'])} | "
                f"{1e3 * r['finger_depth']:.1f} | {1e3 * r['floor_depth']:.1f} | {r['speed']:.2f} |")  # fmt: skip

    total = {fam: defaultdict(float) for fam in families}
    for (cat, fam), r in sorted(rows.items()):
        lines.append(line(cat, fam, r))
        for key, value in r.items():
            if key in ("finger_depth", "floor_depth", "speed"):
                total[fam][key] = max(total[fam][key], value)
            else:
                total[fam][key] += value
    for fam in families:
        lines.append(line("**all**", fam, total[fam]))
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--object-set", default="procedural44")
    parser.add_argument("--pokes", type=int, default=24, help="pokes per object and family")
    parser.add_argument("--pokes-per-episode", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--families", nargs="+", default=["uniform", "press-drag"])
    parser.add_argument("--outliers", type=int, default=0, help="list this many of the worst pokes")
    parser.add_argument("--objects", nargs="+", default=None, help="only these objects (same pokes as in a full run)")
    args = parser.parse_args(argv)
    if args.pokes < 1 or args.pokes_per_episode < 1:
        raise ValueError("--pokes and --pokes-per-episode must be >= 1")
    try:
        load_object_set(args.object_set)
    except (FileNotFoundError, KeyError, ValueError) as e:
        print(f"skipping {args.object_set}: not available ({e})")
        return 0
    start = time.perf_counter()
    rows, outliers = run(args.object_set, args.pokes, args.pokes_per_episode, args.seed, args.families, args.objects)
    print(f"\n{args.object_set}: {args.pokes} pokes per object and family, {args.pokes_per_episode} per "
          f"episode, seed {args.seed}, {time.perf_counter() - start:.0f} s\n")  # fmt: skip
    print(table(rows, args.families))
    if args.outliers:
        print(f"\n{len(outliers)} pokes beyond {OUTLIER}")
        print("(value, quantity, phase, object, scale, family, poke, motion):")
        for o in sorted(outliers, key=lambda o: -o[0] / OUTLIER[o[1]])[: args.outliers]:
            print("  ", round(o[0], 4), *o[1:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
