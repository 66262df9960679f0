"""The replay memory of the reference agents: a compact buffer of point-cloud observations, the
environment contract's rule for which transitions it stores, and its sizing to this machine's RAM.
"""

from __future__ import annotations

import numpy as np
import torch

from nonprehensile_gym.arena import BIN_CENTER


class ReplayBuffer:
    """Compact replay for the dict observations: every observation is stored ONCE (a transition
    refers to its observation and next observation by index, so the final observation of an
    episode is just one more stored observation), as float16:
      points: xyz - BIN_CENTER, (2N, 3) float16, |xyz - centre| < 0.55 m -> rounding <= 0.25 mm;
      flow:   object rows only (the background's is 0 by the env's spec), (N, 3) float16,
              relative rounding <= 2^-11 (<= 0.25 mm for flows up to 0.5 m);
      mask:   not stored, implied by the row order (rows 0..N-1 are the object).
    Observations live in a ring of ``1.2 * buffer_size`` slots (one per transition plus one per
    episode of ~5+ steps); the oldest transitions are dropped when the transitions' ring is full or
    their observation has been overwritten, so with very short episodes fewer than buffer_size
    transitions are kept. Bytes per observation: 18 N (7.2 kB at N = 400: 8.6 GB per 1e6 transitions).
    """

    def __init__(self, buffer_size: int, num_object: int, num_envs: int, device):
        self.size, self.num_object, self.num_envs, self.device = buffer_size, num_object, num_envs, device
        self.obs_slots = buffer_size + buffer_size // 5 + 2 * num_envs
        self.points = np.zeros((self.obs_slots, 2 * num_object, 3), np.float16)  # allocated lazily by the OS
        self.flow = np.zeros((self.obs_slots, num_object, 3), np.float16)
        self.obs_id = np.zeros(buffer_size, np.int64)  # global observation ids (slot = id % obs_slots)
        self.next_obs_id = np.zeros(buffer_size, np.int64)
        self.location = np.zeros(buffer_size, np.int64)
        self.motion = np.zeros((buffer_size, 3), np.float32)
        self.reward = np.zeros(buffer_size, np.float32)
        self.terminated = np.zeros(buffer_size, np.float32)
        self.obs_written = 0  # observations ever written
        self.start = self.end = 0  # global ids of the oldest valid and the next transition

    @staticmethod
    def bytes_needed(buffer_size: int, num_object: int, num_envs: int = 1) -> int:
        obs = (buffer_size + buffer_size // 5 + 2 * num_envs) * (2 * num_object * 3 + num_object * 3) * 2
        return obs + buffer_size * (8 + 8 + 8 + 12 + 4 + 4)

    def __len__(self):
        return self.end - self.start

    def add_obs(self, points: np.ndarray, flow: np.ndarray) -> int:
        """Store one observation (points (2N, 3), flow (2N, 3) float32); returns its id."""
        slot = self.obs_written % self.obs_slots
        self.points[slot] = points - BIN_CENTER
        self.flow[slot] = flow[: self.num_object]
        self.obs_written += 1
        # drop transitions whose observation was overwritten (ids within one vector step may be out of
        # order by < num_envs, hence the margin)
        oldest = self.obs_written - self.obs_slots + self.num_envs
        while self.start < self.end and self.obs_id[self.start % self.size] < oldest:
            self.start += 1
        return self.obs_written - 1

    def add(self, obs_id: int, next_obs_id: int, location: int, motion, reward: float, terminated: bool):
        j = self.end % self.size
        self.obs_id[j], self.next_obs_id[j], self.location[j] = obs_id, next_obs_id, location
        self.motion[j], self.reward[j], self.terminated[j] = motion, reward, float(terminated)
        self.end += 1
        self.start = max(self.start, self.end - self.size)

    def observations(self, ids: np.ndarray):
        """(points (B, 2N, 3), flow (B, 2N, 3)) float32 tensors of the given observation ids."""
        slots = ids % self.obs_slots
        points = torch.from_numpy(self.points[slots].astype(np.float32) + BIN_CENTER.astype(np.float32))
        flow = torch.zeros_like(points)
        flow[:, : self.num_object] = torch.from_numpy(self.flow[slots].astype(np.float32))
        return points.to(self.device), flow.to(self.device)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict:
        j = rng.integers(self.start, self.end, batch_size) % self.size
        t = lambda a: torch.from_numpy(a[j]).to(self.device)
        return {
            "obs": self.observations(self.obs_id[j]),
            "next_obs": self.observations(self.next_obs_id[j]),
            "location": t(self.location),
            "motion": t(self.motion),
            "reward": t(self.reward),
            "terminated": t(self.terminated),
        }

    def state_dict(self) -> dict:
        """The filled part only (a resumed run then continues bit for bit), as tensors sharing the
        arrays' memory: torch.load(mmap=True) then reads a checkpoint's args without its buffer."""
        n_obs = min(self.obs_written, self.obs_slots)
        return dict(
            points=torch.from_numpy(self.points[:n_obs]),
            flow=torch.from_numpy(self.flow[:n_obs]),
            size=self.size,
            obs_slots=self.obs_slots,
            obs_written=self.obs_written,
            start=self.start,
            end=self.end,
            **{
                k: torch.from_numpy(getattr(self, k)[: min(self.end, self.size)])
                for k in ("obs_id", "next_obs_id", "location", "motion", "reward", "terminated")
            },
        )

    def load_state_dict(self, state: dict):
        saved = (state.get("size", self.size), state.get("obs_slots", self.obs_slots))
        if saved != (self.size, self.obs_slots):  # the ids index rings of the saved sizes
            raise ValueError(
                f"--buffer-size, --num-envs: the checkpoint's buffer has {saved[0]} transitions and "
                f"{saved[1]} observation slots, this run's {self.size} and {self.obs_slots}; resume with "
                "the checkpoint's (the defaults of --resume) on a machine with the memory for them"
            )
        n_obs = len(state["points"])
        self.points[:n_obs], self.flow[:n_obs] = np.asarray(state["points"]), np.asarray(state["flow"])
        for k in ("obs_id", "next_obs_id", "location", "motion", "reward", "terminated"):
            getattr(self, k)[: len(state[k])] = np.asarray(state[k])
        self.obs_written, self.start, self.end = state["obs_written"], state["start"], state["end"]


def store_transitions(
    rb: ReplayBuffer, obs_ids, prev_done, next_obs, location, motion, rewards, terminations, infos
) -> list[int]:
    """The boundary rule of the environment's contract, for one vector step (updates obs_ids in place):
    no transition across an episode boundary (NEXT_STEP autoreset: after a done, the next step only
    returns the new episode's first observation, with reward 0) and none with a diverged simulation
    (its observation is a placeholder); termination (success) is stored so that it stops
    bootstrapping, truncation (10 steps) is not: it bootstraps. Every stored observation once.
    Returns the envs whose transition was dropped because their simulation diverged."""
    physics_error = infos.get("_physics_error", np.zeros(len(obs_ids), bool))
    diverged = []
    for i in range(len(obs_ids)):
        if prev_done[i]:  # next_obs[i] is the new episode's first observation: nothing to learn from
            obs_ids[i] = rb.add_obs(next_obs["points"][i], next_obs["goal_flow"][i])
            continue
        if physics_error[i]:  # the env resets on the next step
            diverged.append(i)
            continue
        next_id = rb.add_obs(next_obs["points"][i], next_obs["goal_flow"][i])
        rb.add(obs_ids[i], next_id, location[i], motion[i], rewards[i], terminations[i])
        obs_ids[i] = next_id
    return diverged


def fit_buffer_size(args) -> int:
    """The requested buffer size, or the largest that fits in 60 % of this machine's available RAM."""
    try:
        with open("/proc/meminfo") as f:
            avail = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable"))
    except (OSError, StopIteration):
        return args.buffer_size
    size = args.buffer_size
    while size > 1000 and ReplayBuffer.bytes_needed(size, args.num_points, args.num_envs) > 0.6 * avail:
        size //= 2
    if size != args.buffer_size:
        print(
            f"buffer_size {args.buffer_size} needs {ReplayBuffer.bytes_needed(args.buffer_size, args.num_points) / 1e9:.1f}"
            f" GB; {avail / 1e9:.1f} GB available: using {size}"
        )
    return size
