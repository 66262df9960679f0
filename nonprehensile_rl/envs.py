"""Environment factories of the reference agents: one env (CleanRL's ``make_env`` thunk) and the
vector env the training loop steps, with the hybrid action {"location", "motion"}; and the
snapshots of a vector env's workers that a checkpoint holds."""

from __future__ import annotations

import copy
import multiprocessing
import signal
import time
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, RecordEpisodeStatistics, TimeLimit

import nonprehensile_gym  # noqa: F401  (registers the environment ids)


def env_kwargs(args, split: str | None = None) -> dict:
    """The keyword arguments of ``gym.make(args.env_id, ...)`` that an agent's Args set: points,
    camera resolution, the object set (where one is named) and the split (evaluation)."""
    kwargs = {"num_points": args.num_points, "camera_resolution": args.camera_resolution}
    if args.object_set is not None:
        kwargs["object_set"] = args.object_set
    if split is not None:
        kwargs["split"] = split
    return kwargs


def make_env(env_id: str, seed: int, idx: int, capture_video: bool, run_name: str, **kwargs):
    def thunk():
        if capture_video and idx == 0:
            env = gym.make(env_id, render_mode="rgb_array", **kwargs)
            env = gym.wrappers.RecordVideo(env, f"videos/{run_name}")
        else:
            env = gym.make(env_id, **kwargs)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = Resumable(env, idx)
        env.action_space.seed(seed)
        return env

    return thunk


def make_vector_env(args, run_name: str) -> gym.vector.VectorEnv:
    """``num_envs`` workers (AsyncVectorEnv, one process each, when more than one); gymnasium 1.x
    autoresets in NEXT_STEP mode (the step after a done returns the reset observation with reward
    0): ``store_transitions`` skips that transition."""
    fns = [
        make_env(args.env_id, args.seed + i, i, args.capture_video, run_name, **env_kwargs(args))
        for i in range(args.num_envs)
    ]
    if args.num_envs == 1:
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    return gym.vector.AsyncVectorEnv([_deaf_to_stop_signals(fn) for fn in fns],
                                     autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)  # fmt: skip


def _deaf_to_stop_signals(make):
    """``make``, which in a worker process first ignores SIGINT and SIGTERM: Ctrl-C reaches the
    terminal's whole process group, and the run (``Run``) stops its workers itself after writing
    their snapshots into a checkpoint."""

    def thunk():
        if multiprocessing.parent_process() is not None:  # not the main process's probe of the spaces
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        return make()

    return thunk


def to_tensor(obs: dict, device) -> tuple[torch.Tensor, torch.Tensor]:
    """points, goal_flow of an observation (batched or not) as float32 tensors on ``device``."""
    return (
        torch.as_tensor(obs["points"], dtype=torch.float32, device=device),
        torch.as_tensor(obs["goal_flow"], dtype=torch.float32, device=device),
    )


class Resumable(gym.Wrapper):
    """The outermost wrapper of every training env: a snapshot of the whole env (the episode in
    progress: ``PoseAlign6DEnv.snapshot``, and the counters of the wrappers under it), so that a
    checkpoint captures the running episodes instead of cutting them.

    ``snapshot()`` returns a picklable dict; ``restore(snapshots, pending_resets)`` is called on
    every worker of a vector env with the snapshots of all of them (``vector_restore``) and takes
    its own (``idx``). ``pending_reset``: the vector env was to reset this env on its next step
    (NEXT_STEP autoreset after a done; a restored vector env's workers do not know it): the next
    ``step`` then resets it and returns what the autoreset step returns (the new episode's first
    observation, reward 0, not terminated, not truncated, the reset's info).
    """

    # the state of each wrapper of make_env's stack (the time stamp as the episode's elapsed time)
    WRAPPER_FIELDS = {
        TimeLimit: ("_elapsed_steps",),
        RecordEpisodeStatistics: (
            "episode_count", "episode_returns", "episode_lengths", "time_queue", "return_queue", "length_queue",
        ),  # fmt: skip
        OrderEnforcing: ("_has_reset",),
        PassiveEnvChecker: ("checked_reset", "checked_step", "checked_render", "checked_data_reuse", "_previous_data"),
    }

    def __init__(self, env: gym.Env, idx: int = 0):
        super().__init__(env)
        self.idx, self.pending_reset = idx, False

    def reset(self, **kwargs):
        self.pending_reset = False
        return self.env.reset(**kwargs)

    def step(self, action):
        if self.pending_reset:
            self.pending_reset = False
            obs, info = self.env.reset()
            return obs, 0.0, False, False, info
        return self.env.step(action)

    def _stack(self) -> list[gym.Env]:
        stack, env = [], self.env
        while isinstance(env, gym.Wrapper):
            stack.append(env)
            env = env.env
        return stack

    def snapshot(self) -> dict:
        wrappers = []
        for w in self._stack():
            fields = next((f for cls, f in self.WRAPPER_FIELDS.items() if type(w) is cls), None)
            if fields is None:
                raise ValueError(f"env: cannot snapshot the wrapper {type(w).__name__} (known: "
                                 f"{[c.__name__ for c in self.WRAPPER_FIELDS]}; --capture-video runs cannot resume)")  # fmt: skip
            state = {f: copy.deepcopy(getattr(w, f)) for f in fields}
            if isinstance(w, RecordEpisodeStatistics):
                state["episode_elapsed"] = time.perf_counter() - w.episode_start_time
            wrappers.append((type(w).__name__, state))
        return {"env": self.env.unwrapped.snapshot(), "wrappers": wrappers, "pending_reset": self.pending_reset}

    def restore(self, snapshots: Sequence[dict], pending_resets: Sequence[bool]) -> None:
        snap = snapshots[self.idx]
        stack = self._stack()
        if [type(w).__name__ for w in stack] != [name for name, _ in snap["wrappers"]]:
            raise ValueError(f"env: the snapshot's wrappers {[n for n, _ in snap['wrappers']]} are not this env's "
                             f"{[type(w).__name__ for w in stack]}")  # fmt: skip
        for w, (_, state) in zip(stack, snap["wrappers"]):
            for field, value in state.items():
                if field == "episode_elapsed":
                    w.episode_start_time = time.perf_counter() - value
                else:
                    setattr(w, field, copy.deepcopy(value))
        self.env.unwrapped.restore(snap["env"])
        self.pending_reset = bool(pending_resets[self.idx])


def vector_snapshot(envs: gym.vector.VectorEnv) -> list[dict]:
    """The snapshot of every worker of a vector env made by ``make_vector_env``, in worker order;
    the envs are not touched (a round trip to each worker, no step)."""
    return list(envs.call("snapshot"))


def vector_restore(envs: gym.vector.VectorEnv, snapshots: list[dict], pending_resets: np.ndarray) -> None:
    """Put every worker of a fresh ``make_vector_env`` back into its snapshot; ``pending_resets``
    (num_envs,) bool: the workers whose episode ended on the last step (the loop's prev_done)."""
    if len(snapshots) != envs.num_envs:
        raise ValueError(f"--num-envs: the checkpoint has {len(snapshots)} envs, this run {envs.num_envs}")
    envs.call("restore", snapshots, [bool(p) for p in pending_resets])
