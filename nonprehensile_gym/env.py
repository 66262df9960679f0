"""The Gymnasium environment ``PoseAlign6D-v0`` (and its variants): a thin adapter of
:class:`nonprehensile_gym.task.PoseAlignTask`."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from nonprehensile_gym.config import TaskConfig
from nonprehensile_gym.constants import TIMESTEP
from nonprehensile_gym.primitive import FrameHook
from nonprehensile_gym.task import PoseAlignTask

RENDER_MODES = ("rgb_array",)


class PoseAlign6DEnv(gym.Env):
    """Non-prehensile 6D pose alignment: push and flip an object into a goal pose.

    ## Description
    An object from a 44-object benchmark set lies in a bin (0.45 x 0.54 m floor). A goal
    pose is drawn: with ``goal="6d"`` a stable resting pose of the object with random yaw
    and position; with ``goal="planar"`` the current orientation at a new position. A
    floating two-finger gripper (fingers closed, pointing down) acts by *pokes*: the agent
    picks one point of the observed object point cloud as the contact location and gives
    the motion parameters; the gripper pushes there and the object is let settle. This is
    the task of HACMan (Zhou et al., CoRL 2023) and Diff-HySAC (Le et al., RA-L 2025), built
    on MuJoCo through dm_control with a multi-part CoACD collision model of every object.

    ## Action Space
    ``Dict(location=Discrete(num_points), motion=Box(-1, 1, (3,), float32))``

    | key      | type / shape | meaning                                                           | unit |
    |----------|--------------|-------------------------------------------------------------------|------|
    | location | int in [0, num_points) | index of the contact point among the object points (rows 0..num_points-1) of the CURRENT observation | - |
    | motion   | (3,) in [-1, 1] | push displacement per push, times 3 cm; three pushes (up to 9 cm per axis) | 3 cm |

    ``motion`` may be any real numeric array-like of shape (3,) (float32, float64, ints, a
    list): it is cast to float32, then must be finite and in [-1, 1].

    The poke: the fingertip is placed at p + 4 cm n (n: outward normal at the contact point p,
    from the ray-cast hit) if that is collision-free and reachable; it approaches via
    p + 2 cm n to p, pushes three times to (current fingertip + 3 cm * motion), 0.5 s each
    (the setpoint never leads the fingertip by more than 1 cm in the approach and 3 cm, one
    push, in the pushes: full force, no lunge beyond that), backs
    off without lifting the object until the fingers touch nothing (never teleporting while
    touching; ``info["poke_stuck"]`` if no direction frees them) and leaves; the object
    settles until at rest (linear speed < 5 mm/s and angular speed < 0.05 rad/s for 0.1 s)
    or for at most 2 s. The contact model is in ``nonprehensile_gym.contact``. An invalid poke
    (pre-contact pose in collision or out of reach) runs no motion, counts as a step and
    sets ``info["poke_valid"] = False``. A malformed action (wrong keys, shapes or dtypes,
    non-finite or out-of-range motion, location out of range) raises ``ValueError``.

    ## Observation Space
    ``Dict(points=Box(2N, 3), mask=Box(2N,), goal_flow=Box(2N, 3)[, normals=Box(2N, 3)])``,
    float32, world frame, N = ``num_points`` (400): rows 0..N-1 are object points, rows
    N..2N-1 background points.

    | key       | shape   | meaning                                                         | unit |
    |-----------|---------|-----------------------------------------------------------------|------|
    | points    | (2N, 3) | xyz of the point, cropped to the inside of the bin              | m    |
    | mask      | (2N,)   | 1 for object points, 0 for background (ground-truth segmentation) | -  |
    | goal_flow | (2N, 3) | T_goal T_obj^-1 p - p for object points, 0 for background       | m    |
    | normals   | (2N, 3) | only with ``include_normals=True``: outward unit surface normal of each object point (the n of the poke), 0 for background | - |

    Points come from three virtual depth cameras (front (1.0, 0, 0.715) m, fovy 45 deg;
    left/right (0.2, +-0.4, 0.365) m, fovy 60 deg; all looking at the bin centre
    (0.5, 0, 0.065) m), rendered by ray casting (``mujoco.mj_multiRay``, no OpenGL), cropped
    to the bin, voxel-downsampled (object 5 mm, background 2 cm) and resampled to exactly N
    object and N background points with the environment's seeded generator (random without
    replacement, or padded by repetition).

    ## Rewards
    ``reward = -d``, where d (m) is the mean distance between corresponding points of the
    object and of the goal over the object's fixed 1024-point surface sample. No bonus, no
    scaling (as HACMan). ``info["observed_flow_distance"]`` is HACMan's variant of d, over the
    observed object points only.

    ## Starting State
    An object (uniformly from the split, or from ``objects``) at a scale factor uniformly
    from ``scales``, with random orientation and x, y, dropped onto the floor and settled.
    The goal is checked to be at rest (simulated 0.2 s; replaced by where it settles if it
    moves). A goal is re-drawn while the episode would start solved.

    ``reset(seed=..., options=...)`` takes any subset of these options, so that an
    evaluation can go object by object and a test can set up an exact scene (each replaces
    one random draw; the draws are still made, so the rest of the episode is the one the
    seed gives without the option; except an explicit goal pose, which skips the goal's draws,
    so the later ones differ). Unknown keys and bad values raise ``ValueError``.

    | option       | value | effect |
    |--------------|-------|--------|
    | object       | a name of this environment's objects | the object of the episode |
    | scale        | float in [0.5, 1.5] | the object's scale factor (1.0: longest side 10 cm) |
    | goal         | "6d", "planar" or a (7,) pose (x, y, z m; quaternion w, x, y, z) | the goal mode of this episode, or the exact goal pose (used as given) |
    | initial_pose | a (7,) pose inside the bin | placed there and settled like a drop |

    ## Episode End
    - Termination: success, d < ``success_distance`` (0.03 m).
    - Truncation: 10 steps (``max_episode_steps`` of the registered ids), or a diverged
      simulation (non-finite state, a MuJoCo warning that corrupts the step, the object
      out of the bin), reported in ``info["physics_error"]``. The observation of such a
      transition is a placeholder of the right shapes (every point at the crop's centre):
      **a transition with ``"physics_error"`` in its info must not enter a replay buffer**.
      The next call must be ``reset()``.

    ## Writing an agent (vector environments)
    With ``gymnasium.vector`` (Sync or Async) the rule at an episode boundary depends on
    the autoreset mode; both are tested:
    - ``NEXT_STEP`` (Gymnasium 1.x's default): the step that ends an episode returns its
      true last observation; the NEXT step of that sub-environment ignores the action and
      returns the reset observation with reward 0, terminated = truncated = False. Skip that
      transition: keep a ``done`` flag per sub-environment from the previous step and do
      not store a transition whose previous step was done (with 10-step episodes, every
      11th transition is such a reset step).
    - ``SAME_STEP``: the ending step returns the reset observation; the true last
      observation is ``infos["final_obs"][i]`` and the ending step's info is
      ``infos["final_info"]`` (``physics_error`` appears there). Store (obs, action,
      reward, final_obs) for that sub-environment.
    In both modes: bootstrap on truncation by the time limit, not on termination; never
    store a transition whose info holds ``physics_error``.

    ## Information
    ``is_success``, ``distance`` (m), ``observed_flow_distance`` (m), ``poke_valid``,
    ``poke_invalid_reason``, ``poke_stuck``, ``object``, ``category``, ``split``, ``scale``,
    ``object_pose`` and ``goal_pose`` ((7,): position m, quaternion w x y z),
    ``physics_steps`` and ``settle_steps`` (of this step; at reset, the drop's),
    ``physics_error`` when the simulation diverged, and ``poke_frames`` (a list of
    (H, W, 3) uint8 frames of the poke, the gripper visible) when ``render_poke_fps`` is set.

    ## Arguments

    | argument              | default          | description |
    |-----------------------|------------------|-------------|
    | object_set            | "procedural44"   | set name ("procedural44", "cube", "housekeep44" once imported) or a folder path |
    | split                 | "train"          | "train", "unseen_instance", "unseen_category" or "all" |
    | objects               | None             | restrict to these object names (of the split) |
    | goal                  | "6d"             | "6d" (stable pose goals) or "planar" (same orientation, new position) |
    | num_points            | 400              | object points and background points in each observation |
    | camera_resolution     | (128, 128)       | pixels (height, width) of each depth camera, or one int |
    | depth_noise           | None             | None (exact), a DepthNoise or a dict(depth_std m, depth_std_per_m, dropout) |
    | include_normals       | False            | add the ``normals`` key (2N, 3) to the observation |
    | success_distance      | 0.03             | success threshold on the mean corresponding-point distance, m |
    | density               | 50.0             | object density, kg/m^3 |
    | friction              | (0.5, 0.005, 0.0001) | object and bin friction (sliding, torsional, rolling) |
    | friction_scale_range  | (1.0, 1.0)       | per-episode factor on sliding friction, uniform (domain randomisation) |
    | scales                | (0.8, 0.9, 1.0, 1.1, 1.2) | per-episode object scale factors |
    | poke_params           | PokeParams()     | the primitive's distances, durations and settle thresholds |
    | config                | None             | a TaskConfig holding all of the above; the keywords above override its fields |
    | render_mode           | None             | None or "rgb_array" (MuJoCo renderer; needs EGL or OSMesa) |
    | render_size           | (480, 640)       | rendered frame (height, width), px |
    | render_poke_fps       | None             | with render_mode "rgb_array": frames per simulated second recorded during each poke into ``info["poke_frames"]`` |

    The task's options are the fields of :class:`nonprehensile_gym.config.TaskConfig`
    (one source of truth, shared with the dm_env suite); the last four rows are the
    adapter's own.

    ## Version History
    - v0 (package 0.3.1): a sampled goal must stay at rest for 1 s (was 0.2 s), checked again
      after it settles: under the implicit integrator objects lying on a curved face roll on
      slowly, and 43 of 200 planar goals had not been at rest; 6D goals are unchanged (0 of 200).
    - v0 (package 0.3.0): physics only, so episodes differ from 0.2.0. MuJoCo's implicit
      integrator (``contact.INTEGRATOR``) instead of semi-implicit Euler, whose explicit
      gyroscopic term blew up thin light objects spinning fast (the marker at scale 0.8
      diverged in about 1 of 6 random-poke episodes); the push's setpoint may lead the
      fingertip by 3 cm (``primitive.PUSH_LEAD``, one push; the approach keeps 1 cm), which
      lets the finger tip boxes over (the planner's greedy cube flips 0.35 -> 0.75).
    - v0 (package 0.2.0): ``reset(options=...)`` (object, scale, goal, initial pose);
      ``include_normals``; ``success_distance``; ``render_poke_fps``; ``motion`` accepts
      any real numeric (3,) array; the spec states the boundary and physics-error rules;
      ``info["poke_stuck"]``. Physics: a stiff contact model for gram-scale objects
      (``contact.py``: direct stiffness-damping, elliptic cone, finger friction 1.5), a
      1 cm cap on the setpoint's lead in the pushes, a retreat that never lifts or carries the object,
      stable poses (the 6D goals) recomputed under that contact. Episodes differ from 0.1.0.
    - v0 (package 0.1.0): initial release (object library format 1, multi-part CoACD
      collision, ray-cast observations, early settling).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 2}

    def __init__(self, render_mode: str | None = None, render_size: tuple[int, int] = (480, 640),
                 render_poke_fps: float | None = None, config: TaskConfig | None = None,
                 **options: Any):  # fmt: skip
        if render_mode not in (None, *RENDER_MODES):
            raise ValueError(f"render_mode: unknown {render_mode!r}; valid: {[None, *RENDER_MODES]}")
        if render_poke_fps is not None:
            if render_mode != "rgb_array":
                raise ValueError("render_poke_fps: needs render_mode='rgb_array'")
            if not (isinstance(render_poke_fps, (int, float)) and 0 < render_poke_fps <= 1.0 / TIMESTEP):
                raise ValueError(f"render_poke_fps: must be in (0, {1.0 / TIMESTEP:g}] frames per simulated "
                                 f"second, got {render_poke_fps!r}")  # fmt: skip
        self.config = TaskConfig.from_kwargs(config, **options)
        self.task = PoseAlignTask(self.config)
        n = self.config.num_points
        self.num_points = n
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        self.render_poke_fps = render_poke_fps
        self.action_space = spaces.Dict(
            {"location": spaces.Discrete(n), "motion": spaces.Box(-1.0, 1.0, (3,), np.float32)}
        )
        self.observation_space = spaces.Dict(
            {key: spaces.Box(low, high, dtype=np.float32) for key, (low, high) in self.task.observation_bounds().items()}
        )
        self._renderer = None
        self._needs_reset = True

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        obs, info = self.task.reset(self.np_random, options)
        self._needs_reset = False
        return obs, info

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the episode ended; call reset()")
        frames: list[np.ndarray] = []
        hook = None
        if self.render_poke_fps is not None:
            every = max(1, round(1.0 / (self.render_poke_fps * TIMESTEP)))
            hook = FrameHook(every, lambda: frames.append(self.render()))
        t = self.task.step(action, self.np_random, frame_hook=hook)
        if hook is not None:
            t.info["poke_frames"] = frames
        self._needs_reset = t.terminated or t.truncated
        return t.observation, t.reward, t.terminated, t.truncated, t.info

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> dict[str, Any]:
        """The environment's whole state: the task's episode (physics, goal, last observed
        points; ``PoseAlignTask.snapshot``), the random generator and whether a reset is due.
        ``restore(snapshot)`` on this env, or on another made with the same arguments (another
        process included), continues with exactly the episode this one would have had: the
        same actions give the same observations, rewards and infos bit for bit. It pickles
        (numpy arrays, numbers, strings and a ``mujoco.MjData``), for checkpoints and for the
        workers of a vector env."""
        rng = self._np_random
        return {
            "task": self.task.snapshot(),
            "np_random": None if rng is None else rng.bit_generator.state,
            "np_random_seed": self._np_random_seed,
            "needs_reset": self._needs_reset,
        }

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Return to a ``snapshot()`` of an environment made with the same arguments."""
        self.task.restore(snapshot["task"])
        if snapshot["np_random"] is None:
            self._np_random = None
        else:
            self._np_random = np.random.Generator(getattr(np.random, snapshot["np_random"]["bit_generator"])())
            self._np_random.bit_generator.state = snapshot["np_random"]
        self._np_random_seed = snapshot["np_random_seed"]
        self._needs_reset = snapshot["needs_reset"]

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from nonprehensile_gym.rendering import FrameRenderer

            self._renderer = FrameRenderer(self.render_size)
        return self._renderer.render(self.task.physics)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
