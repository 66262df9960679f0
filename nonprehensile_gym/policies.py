"""Policies that prove the task solvable and the primitive sound.

:func:`planar_push_policy`, a scripted pusher, reads only the observation (points, goal
flow and the ``normals`` key of ``include_normals=True``), like a learned agent; it works in
``AsyncVectorEnv`` workers. The search planner below it is PRIVILEGED (it simulates the
environment's own state) and is an upper reference, not an agent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nonprehensile_gym.geometry import rotation_matrix, tilt_angle, up_in_object
from nonprehensile_gym.primitive import poke as _simulate_poke

PUSH_REACH = 0.09
"""Largest displacement of one poke (3 pushes x 3 cm per unit motion), m."""

PUSH_HEIGHT_FRACTION = 2.0 / 3.0
"""The pusher contacts the lower part of the object (this fraction of its observed
height): a push high up tips it over."""

MAX_NORMAL_Z = 0.5
"""Contact normals steeper than this (|n_z|) press down rather than push sideways."""

INELIGIBLE_PENALTY = 2.0
"""Added to the score of points outside the eligible band (scores lie in [-1, 1])."""

SCORE_TIE = 1e-3
"""Scores within this of the best are ties, broken by the generator."""

MIN_GOAL_DISTANCE = 1e-6
"""A horizontal goal flow shorter than this (m) leaves nothing to push."""


def planar_push_policy(obs: dict, rng: np.random.Generator | None = None, overshoot: float = 0.02) -> dict:
    """Push the object toward its goal position.

    The goal direction d is the mean horizontal goal flow of the object points. The
    contact point is the one whose outward normal best opposes d (pushing along -n moves
    the object along -n), among points with a mostly horizontal normal in the lower two
    thirds of the object. The motion is d, lengthened by ``overshoot`` (m) because the
    finger starts at the surface, in units of ``PUSH_REACH``.

    Args:
        obs: an observation of an environment made with ``include_normals=True``: points,
            mask, goal_flow (2N, 3) / (2N,) and normals (2N, 3).
        rng: breaks ties among equally good points (None: the first).
    Returns:
        An action dict of the environment.
    Raises:
        ValueError: the observation has no ``normals``.
    """
    if "normals" not in obs:
        raise ValueError("obs: has no 'normals'; make the environment with include_normals=True")
    n = int(np.sum(obs["mask"] > 0.5))  # rows 0..n-1 are the object points
    points = obs["points"][:n].astype(np.float64)
    normals = obs["normals"][:n].astype(np.float64)
    flow = obs["goal_flow"][:n].astype(np.float64)
    d = flow.mean(axis=0)
    d[2] = 0.0
    dist = float(np.linalg.norm(d))
    if dist < MIN_GOAL_DISTANCE:
        return {"location": 0, "motion": np.zeros(3, np.float32)}
    direction = d / dist
    z = points[:, 2]
    low = z <= z.min() + (z.max() - z.min()) * PUSH_HEIGHT_FRACTION
    horizontal = np.abs(normals[:, 2]) < MAX_NORMAL_Z
    score = normals @ direction  # -1: the normal points straight away from the goal
    score = np.where(low & horizontal, score, score + INELIGIBLE_PENALTY)
    best = np.flatnonzero(score <= score.min() + SCORE_TIE)
    location = int(best[0] if rng is None else rng.choice(best))
    motion = direction * min((dist + overshoot) / PUSH_REACH, 1.0)
    return {"location": location, "motion": motion.astype(np.float32)}


POLICY_STREAM = 1
"""The spawn key of an episode seed's policy branch (the env draws from the seed itself)."""


def evaluate(env, policy, episodes: int, seed: int) -> dict:
    """Run ``policy(obs, rng)`` for ``episodes`` episodes (seeds ``seed``, ``seed + 1``, ...)
    of a Gymnasium env made by ``gymnasium.make`` (TimeLimit-wrapped). Returns success
    rate, mean final distance (m) and mean steps.

    Episode ``k``'s ``rng`` is the policy branch of its reset seed,
    ``SeedSequence(seed + k, spawn_key=(POLICY_STREAM, 0))`` (the numpy stream of
    ``nonprehensile_rl.evaluation.policy_streams``), never the env's own stream."""
    successes, distances, steps = [], [], []
    for k in range(episodes):
        rng = np.random.default_rng(np.random.SeedSequence(seed + k, spawn_key=(POLICY_STREAM, 0)))
        obs, info = env.reset(seed=seed + k)
        done, t = False, 0
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, rng))
            done, t = terminated or truncated, t + 1
        successes.append(bool(info["is_success"]))
        distances.append(info["distance"])
        steps.append(t)
    return {
        "episodes": episodes,
        "success_rate": float(np.mean(successes)),
        "mean_final_distance": float(np.mean(distances)),
        "mean_steps": float(np.mean(steps)),
    }


# ==========================================================================================
# The oracle search planner (PRIVILEGED: it reads and simulates the environment's state).

TILT_GOAL_ANGLE = float(np.deg2rad(20.0))
"""Above this tilt error (rad) the "rotate" candidates turn the object toward the goal's
up-vector; below it they turn it about the vertical (yaw)."""

TOP_BAND = 0.8
"""Press-and-drag candidates contact the top of the object: points above this fraction of
its observed height."""

RIM_BAND = 0.3
"""Lift-edge candidates contact the bottom rim: points below this fraction of its height."""

PUSH_YAW_SPREAD = float(np.deg2rad(15.0))
"""Push candidates spread their direction around the goal direction by this (std, rad)."""

MIN_IMPROVEMENT = 1e-3
"""A search batch improves on the current state when its best score is lower by more than
this, m; otherwise the planner may draw another batch (``k_max``)."""

GAP_SHARE = 0.5
"""Default ``gap_share``: near the goal, escalate until a batch closes half the way to success
(measured on procedural44 6D goals, 3 episodes per object: 0.87 with 0, 0.91 with 0.5; README)."""

MAX_REQUIRED = 0.01
"""The most improvement (m) ``gap_share`` ever asks of a batch before it stops escalating."""

ESCALATION = 4
"""Default k_max / k: a stuck step may simulate up to 4 batches of k (measured: on procedural44
6D goals, one episode per object, greedy K = 48 solves 0.84 without escalation and 0.93 with it;
README)."""

CANDIDATE_MIX = {"uniform": 0.2, "push": 0.25, "rotate": 0.25, "press_drag": 0.15, "lift_edge": 0.15}
"""Default share of each candidate family in one search (see ``OracleSearchPolicy``)."""


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(norm, 1e-12)


@dataclass
class SearchResult:
    """What one search found.

    Attributes:
        action: the chosen action dict (``location`` int, ``motion`` (3,) float32).
        family: candidate family of the chosen poke.
        predicted_distance: corresponding-point distance after the chosen poke, m (the env is
            deterministic: stepping the action gives exactly this).
        predicted_score: its score (distance + tilt term), m.
        lookahead_score: best score reached within the lookahead (= predicted_score when
            ``beam`` is 0), m.
        simulated_pokes: candidate pokes simulated by this search (valid or not).
        valid_pokes: of those, pokes that ran (pre-contact pose free and reachable).
        diverged_pokes: of the first pokes, those whose simulation diverged (dropped from the
            search, and counted so that the planner's candidates soak the physics too).
    """

    action: dict
    family: str
    predicted_distance: float
    predicted_score: float
    lookahead_score: float
    simulated_pokes: int
    valid_pokes: int
    diverged_pokes: int = 0


class OracleSearchPolicy:
    """Search planner that uses the simulator itself as its model. PRIVILEGED.

    **Privileged**: it reads the environment's internal state (``env.unwrapped.task``: the
    physics state, the object and goal poses, the surface normals of the observed points)
    and simulates candidate pokes on it, which no real robot or learned agent can do. It is
    an upper reference for what the poke primitive can achieve on a task ("is the task
    solvable at all"), not a baseline to compare learned agents with on equal terms.

    One call: save the physics state; simulate K candidate pokes from it
    (``task.poke(location, motion)``, restoring the state after each); score the outcome;
    with ``beam`` > 0, expand the ``beam`` best outcomes by ``k2`` further pokes each
    (two-poke lookahead: contact points there come from a fresh ray-cast of the cameras,
    drawn with the policy's own generator); restore the state bit for bit; return the first
    poke of the best sequence (receding horizon: the next call re-plans from the real
    observation). A candidate that already reaches success is taken at once.

    Score of an outcome (m, lower is better):
        distance + ``tilt_weight`` * tilt * r,
    distance: mean corresponding-point distance to the goal (the success metric, m); tilt:
    angle between the object's and the goal's up-vectors in the object frame (rad; zero when
    the object rests on the goal's face whatever its yaw); r: the object's mean surface
    radius (m), so both terms are lengths. The tilt term rewards a face change that the
    distance alone may not (a half-finished flip can move points away from the goal).

    Candidate families (shares in ``mix``; location = an object point of the cloud, motion
    in [-1, 1]^3 in units of the primitive's 3 cm per push):
    - ``uniform``: uniform point, uniform motion (keeps the search complete);
    - ``push``: a point whose normal opposes the horizontal direction to the goal, in the
      lower two thirds, pushed toward the goal by about the remaining distance;
    - ``rotate``: the rotation that takes the object's current up-vector to the goal's
      (yaw toward the goal once the face is right) gives each point p the velocity
      w x (p - c); a point where that velocity presses into the surface, weighted by its
      lever arm, pushed along it, half of them with a downward press (press-and-drag);
    - ``press_drag``: a point on the top fifth pressed down and dragged horizontally (rolls
      or topples the object over an edge);
    - ``lift_edge``: a point on the bottom rim pushed inward and upward (pries the edge up).

    The search never touches the environment's generator (observations are not taken, so
    ``env.np_random`` is not consumed); every draw comes from the policy's own generator,
    seeded by ``seed``. Cost: K (up to k_max while nothing improves) + beam * k2 simulated
    pokes per call (about 10-25 ms each on one core).

    Args:
        k: candidate pokes simulated from the current state (>= 1).
        beam: outcomes expanded by a second poke (0: greedy one-step search).
        k2: candidate second pokes per expanded outcome.
        k_max: most first pokes per call (>= k; default ``ESCALATION`` * k): while no candidate
            so far improves the score by ``MIN_IMPROVEMENT``, another k are drawn and simulated,
            up to k_max (k_max = k: one batch, no escalation).
        gap_share: a batch must also improve the score by this share of its excess over the
            success distance (at most ``MAX_REQUIRED``) to stop the escalation (0: only
            ``MIN_IMPROVEMENT``).
        tilt_weight: weight of the tilt term in the score (0: distance only).
        seed: seed of the policy's generator.
        mix: share of each candidate family (keys of ``CANDIDATE_MIX``), normalised.
        overshoot: added to the remaining distance by ``push`` candidates, m (the finger
            starts at the surface, not at the centre).
    """

    def __init__(self, k: int = 48, beam: int = 0, k2: int = 16, tilt_weight: float = 0.5, seed: int = 0,
                 mix: dict[str, float] | None = None, overshoot: float = 0.02, k_max: int | None = None,
                 gap_share: float = GAP_SHARE):  # fmt: skip
        mix = dict(CANDIDATE_MIX if mix is None else mix)
        unknown = sorted(set(mix) - set(CANDIDATE_MIX))
        if unknown or not mix or any(v < 0 for v in mix.values()) or sum(mix.values()) <= 0:
            raise ValueError(f"mix: non-negative shares of {sorted(CANDIDATE_MIX)} with a positive sum, "
                             f"got {mix!r}")  # fmt: skip
        k_max = ESCALATION * k if k_max is None else k_max
        if k < 1 or beam < 0 or k2 < 1 or tilt_weight < 0 or k_max < k or not 0 <= gap_share <= 1:
            raise ValueError(f"need k >= 1, beam >= 0, k2 >= 1, tilt_weight >= 0, k_max >= k, 0 <= gap_share "
                             f"<= 1; got k={k}, beam={beam}, k2={k2}, tilt_weight={tilt_weight}, k_max={k_max}, "
                             f"gap_share={gap_share}")  # fmt: skip
        self.k, self.beam, self.k2, self.k_max = int(k), int(beam), int(k2), int(k_max)
        self.tilt_weight = float(tilt_weight)
        self.gap_share = float(gap_share)
        self.mix = {name: share / sum(mix.values()) for name, share in mix.items()}
        self.overshoot = float(overshoot)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.last_search: SearchResult | None = None

    def reset(self, seed: int | None = None) -> None:
        """Re-seed the policy's generator (e.g. per episode)."""
        self.seed = self.seed if seed is None else seed
        self.rng = np.random.default_rng(self.seed)

    def __call__(self, env, obs: dict | None = None) -> dict:
        """The action for the environment's current state (``obs`` is not needed: the planner
        reads the observed points and normals from the task, the same rows as ``obs``)."""
        return self.search(env).action

    # ------------------------------------------------------------------ search
    def search(self, env) -> SearchResult:
        """Plan one poke from the current state; the state is restored exactly afterwards."""
        task = env.unwrapped.task
        physics, episode = task.physics, task.episode
        root = physics.save_state()
        radius = float(np.linalg.norm(episode.surface_points, axis=1).mean())
        simulated = valid = diverged = 0
        success = task.config.success_distance
        try:
            here = self._score(task, task.distance(), radius)
            first, outcomes = [], []  # outcomes: (score, distance, index into first, state after)
            solved = False
            while not solved:
                batch = self._candidates(task, episode.object_points, episode.object_normals, self.k)
                for i, (location, motion, _) in enumerate(batch, start=len(first)):
                    result = task.poke(location, motion.astype(np.float64))
                    simulated += 1
                    diverged += result.error is not None
                    if result.valid and result.error is None:
                        valid += 1
                        distance = task.distance()
                        state = physics.save_state() if self.beam else None
                        outcomes.append((self._score(task, distance, radius), distance, i, state))
                    physics.restore_state(root)
                    if outcomes and outcomes[-1][1] < success and outcomes[-1][2] == i:
                        solved = True  # success now: nothing can beat it within the budget
                        break
                first += batch
                # escalation: no candidate of the batches so far improves on the current state
                # (a stuck face, a fine final alignment): draw k more, up to k_max in all
                improved = outcomes and min(o[0] for o in outcomes) < here - self._required(here, success)
                if improved or len(first) + self.k > self.k_max:
                    break
            if not outcomes:  # every candidate was invalid: the step will be an invalid poke
                location, motion, family = first[0]
                action = {"location": int(location), "motion": motion}
                self.last_search = SearchResult(action, family, task.distance(), float("inf"), float("inf"),
                                                simulated, 0, diverged)  # fmt: skip
                return self.last_search
            outcomes.sort(key=lambda o: (o[0], o[2]))
            values = {o[2]: o[0] for o in outcomes}
            if self.beam and outcomes[0][1] >= success:
                for score, _, i, state in self._distinct(outcomes)[: self.beam]:
                    physics.restore_state(state)
                    best, n_sim, n_valid = self._expand(task, radius)
                    simulated, valid = simulated + n_sim, valid + n_valid
                    values[i] = min(score, best)
                physics.restore_state(root)
            # the best value, ties broken by the better first outcome, then by draw order
            score, distance, i, _ = min(outcomes, key=lambda o: (values[o[2]], o[0], o[2]))
            location, motion, family = first[i]
            action = {"location": int(location), "motion": motion}
            self.last_search = SearchResult(action, family, distance, score, values[i], simulated, valid, diverged)
            return self.last_search
        finally:
            physics.restore_state(root)

    def _required(self, here: float, success: float) -> float:
        """Improvement of the score (m) a batch must find for the search to stop escalating:
        ``MIN_IMPROVEMENT``, or with ``gap_share`` > 0 that share of the way to the success
        distance, capped at ``MAX_REQUIRED`` (near the goal a small step is not enough)."""
        gap = max(here - success, 0.0)
        return max(MIN_IMPROVEMENT, min(self.gap_share * gap, MAX_REQUIRED))

    def _expand(self, task, radius: float) -> tuple[float, int, int]:
        """Best score of ``k2`` second pokes from the current (settled) state, contact points
        from a fresh cast of the task's cameras. The caller restores the state."""
        physics = task.physics
        cloud = task.cameras.point_cloud(physics.model.ptr, physics.data.ptr, physics.visual_geom,
                                         self.rng, task.depth_noise)  # fmt: skip
        if len(cloud.object_points) == 0:
            return float("inf"), 0, 0
        here = physics.save_state()
        best, simulated, valid = float("inf"), 0, 0
        for location, motion, _ in self._candidates(task, cloud.object_points, cloud.object_normals, self.k2):
            result = _simulate_poke(physics, cloud.object_points[location], cloud.object_normals[location],
                                    motion.astype(np.float64), task.config.poke_params)  # fmt: skip
            simulated += 1
            if result.valid and result.error is None:
                valid += 1
                distance = task.distance()
                best = min(best, self._score(task, distance, radius))
            physics.restore_state(here)
            if best < task.config.success_distance:
                break
        return best, simulated, valid

    @staticmethod
    def _distinct(outcomes: list) -> list:
        """Outcomes with distinct scores (many candidates miss the object and leave the same
        state: expanding it twice would waste the beam)."""
        seen, kept = set(), []
        for o in outcomes:
            key = round(o[0], 6)
            if key not in seen:
                seen.add(key)
                kept.append(o)
        return kept

    def _score(self, task, distance: float, radius: float) -> float:
        """distance + tilt_weight * tilt * radius, m (see the class docstring)."""
        if not self.tilt_weight:
            return distance
        tilt = tilt_angle(task.physics.object_quaternion(), task.episode.goal_quaternion)
        return distance + self.tilt_weight * tilt * radius

    # ------------------------------------------------------------------ candidates
    def _candidates(self, task, points: np.ndarray, normals: np.ndarray, count: int) -> list:
        """``count`` candidate pokes on a cloud.

        Args:
            points: (M, 3) object points, world frame, m; normals: (M, 3) outward unit normals.
        Returns:
            [(location index into points, motion (3,) float32 in [-1, 1], family)] * count.
        """
        rng = self.rng
        names = list(self.mix)
        counts = rng.multinomial(count, [self.mix[n] for n in names])
        physics, episode = task.physics, task.episode
        centre = physics.object_position()
        quat = physics.object_quaternion()
        z = points[:, 2]
        height = (z - z.min()) / max(float(np.ptp(z)), 1e-6)  # 0 at the lowest visible point, 1 at the top
        to_goal = episode.goal_position - centre
        to_goal[2] = 0.0
        goal_dir = _unit(to_goal)
        goal_dist = float(np.linalg.norm(to_goal))
        omega = self._goal_rotation(quat, episode.goal_quaternion)
        out = []
        for name, n in zip(names, counts):
            for _ in range(int(n)):
                draw = getattr(self, f"_{name}")
                out.append((*draw(rng, points, normals, height, centre, goal_dir, goal_dist, omega), name))
        order = rng.permutation(len(out))  # interleave the families (the early-success exit)
        return [(int(out[i][0]), np.clip(out[i][1], -1.0, 1.0).astype(np.float32), out[i][2]) for i in order]

    @staticmethod
    def _goal_rotation(quat: np.ndarray, goal_quat: np.ndarray) -> np.ndarray:
        """(3,) world rotation vector (rad) the candidates aim at: the tilt that takes the goal's
        up-vector (object frame) to world +z while the face is wrong, else the yaw to the goal."""
        rotation = rotation_matrix(quat)
        tilt = tilt_angle(quat, goal_quat)
        if tilt > TILT_GOAL_ANGLE:
            should_be_up = rotation @ up_in_object(goal_quat)  # world direction of the goal's "up"
            axis = np.cross(should_be_up, (0.0, 0.0, 1.0))
            return _unit(axis) * tilt
        relative = rotation_matrix(goal_quat) @ rotation.T
        angle = float(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1.0, 1.0)))
        axis = np.array([relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0],
                         relative[1, 0] - relative[0, 1]])  # fmt: skip
        return _unit(axis) * angle if np.linalg.norm(axis) > 1e-9 else np.zeros(3)

    @staticmethod
    def _pick(rng, weights: np.ndarray) -> int | None:
        total = float(weights.sum())
        if not total > 0:
            return None
        return int(rng.choice(len(weights), p=weights / total))

    def _uniform(self, rng, points, normals, height, centre, goal_dir, goal_dist, omega):
        return int(rng.integers(len(points))), rng.uniform(-1.0, 1.0, 3)

    def _push(self, rng, points, normals, height, centre, goal_dir, goal_dist, omega):
        if goal_dist < 1e-4:
            return self._press_drag(rng, points, normals, height, centre, goal_dir, goal_dist, omega)
        facing = np.maximum(-(normals @ goal_dir), 0.0)  # the normal points away from the goal
        i = self._pick(rng, facing * (height < PUSH_HEIGHT_FRACTION) * (np.abs(normals[:, 2]) < 0.6))
        if i is None:
            return self._uniform(rng, points, normals, height, centre, goal_dir, goal_dist, omega)
        yaw = rng.normal(0.0, PUSH_YAW_SPREAD)
        c, s = np.cos(yaw), np.sin(yaw)
        direction = np.array([c * goal_dir[0] - s * goal_dir[1], s * goal_dir[0] + c * goal_dir[1], 0.0])
        reach = (goal_dist + self.overshoot) / PUSH_REACH * rng.uniform(0.6, 1.3)
        motion = direction * min(max(reach, 0.1), 1.0)
        motion[2] = rng.uniform(-0.3, 0.1)
        return i, motion

    def _rotate(self, rng, points, normals, height, centre, goal_dir, goal_dist, omega):
        angle = float(np.linalg.norm(omega))
        if angle < np.deg2rad(5.0):
            return self._push(rng, points, normals, height, centre, goal_dir, goal_dist, omega)
        velocity = np.cross(omega / angle, points - centre)  # per radian, m
        lever = np.linalg.norm(velocity, axis=1)
        presses = np.maximum(-np.einsum("ij,ij->i", normals, _unit(velocity)), 0.0)
        i = self._pick(rng, presses * lever)
        if i is None:
            return self._uniform(rng, points, normals, height, centre, goal_dir, goal_dist, omega)
        motion = _unit(velocity[i]) * rng.uniform(0.5, 1.0)
        if rng.random() < 0.5:  # press-and-drag: friction under the finger carries the surface along
            motion[2] -= rng.uniform(0.3, 1.0)
        return i, motion

    def _press_drag(self, rng, points, normals, height, centre, goal_dir, goal_dist, omega):
        i = self._pick(rng, (height > TOP_BAND).astype(float))
        if i is None:
            i = int(np.argmax(height))
        heading = rng.uniform(-np.pi, np.pi)
        magnitude = rng.uniform(0.5, 1.0)
        return i, np.array([magnitude * np.cos(heading), magnitude * np.sin(heading), -rng.uniform(0.3, 1.0)])

    def _lift_edge(self, rng, points, normals, height, centre, goal_dir, goal_dist, omega):
        i = self._pick(rng, ((height < RIM_BAND) & (np.abs(normals[:, 2]) < 0.5)).astype(float))
        if i is None:
            return self._uniform(rng, points, normals, height, centre, goal_dir, goal_dist, omega)
        inward = -normals[i].copy()
        inward[2] = 0.0
        motion = _unit(inward) * rng.uniform(0.3, 1.0)
        motion[2] = rng.uniform(0.3, 1.0)
        return i, motion
