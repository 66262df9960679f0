"""No divergence, whatever the policy: the lightest object at the smallest scale survives
the pokes that blew up the simulation under MuJoCo's explicit Euler integrator, the
hardest presses, and a fast spin in free flight (the mechanism behind those blow-ups)."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import nonprehensile_gym  # noqa: F401
from nonprehensile_gym.constants import SCALE_FACTORS


def _lightest(objects) -> str:
    volumes = {n: objects[n].mass_properties.volume for n in objects.names("all")}
    return min(volumes, key=volumes.get)


@pytest.fixture(scope="module")
def lightest_env(procedural44):
    name = _lightest(procedural44)
    return gym.make("PoseAlign6D-v0", split="all", objects=(name,))


def test_a_fast_spin_keeps_its_energy(lightest_env):
    """The lightest object (the marker: its axial inertia is 1/24 of its transverse one)
    spinning at 300 rad/s about its axis with a 5 rad/s tumble, in free flight without
    gravity: its rotational energy stays within 2 % over 0.2 s. Explicit Euler gained
    thousands of times its energy in 0.1 s here and raised mjWARN_BADQACC."""
    env = lightest_env
    env.reset(seed=0, options={"scale": min(SCALE_FACTORS)})
    physics = env.unwrapped.task.physics
    m, d = physics.raw_model, physics.raw_data
    saved = physics.save_state()
    gravity = m.opt.gravity.copy()
    try:
        j, q = physics._ids()["object_dof"], physics._ids()["object_qpos"]
        body = m.geom_bodyid[physics.visual_geom]
        inertia = m.body_inertia[body]
        axis = int(np.argmin(inertia))
        assert inertia[axis] < inertia.max() / 10  # a thin object, as the test needs
        m.opt.gravity[:] = 0.0
        d.qpos[q : q + 3] = (0.5, 0.0, 0.5)  # in the air, touching nothing
        spin = np.zeros(3)
        spin[axis], spin[(axis + 1) % 3] = 300.0, 5.0
        d.qvel[j : j + 6] = (0.0, 0.0, 0.0, *spin)
        mujoco.mj_forward(m, d)
        energy = 0.5 * np.sum(inertia * d.qvel[j + 3 : j + 6] ** 2)
        mujoco.mj_step(m, d, nstep=100)
        assert physics.divergence() is None
        after = 0.5 * np.sum(inertia * d.qvel[j + 3 : j + 6] ** 2)
        assert abs(after / energy - 1.0) < 0.02
    finally:
        m.opt.gravity[:] = gravity
        physics.restore_state(saved)


# Episodes of uniform random pokes that diverged under explicit Euler (mjWARN_BADQACC on the
# angular velocity of the marker, 0.43 g at scale 0.8), each at its first poke: the reset seed
# is SeedSequence([7, 0, e]).generate_state(1)[0] and the pokes come from default_rng([8, 0, e]).
EULER_BLOW_UPS = (16, 18, 26)


@pytest.mark.parametrize("episode", EULER_BLOW_UPS)
def test_random_pokes_that_diverged_under_euler(lightest_env, episode):
    env = lightest_env
    seed = int(np.random.SeedSequence([7, 0, episode]).generate_state(1)[0])
    rng = np.random.default_rng([8, 0, episode])
    env.reset(seed=seed, options={"scale": min(SCALE_FACTORS)})
    for _ in range(3):
        action = {"location": int(rng.integers(400)), "motion": rng.uniform(-1, 1, 3).astype(np.float32)}
        _, _, terminated, _, info = env.step(action)
        assert "physics_error" not in info, info["physics_error"]
        if terminated:
            break


@pytest.mark.parametrize("heading", range(4))
def test_the_hardest_presses_on_the_lightest_object(lightest_env, heading):
    """Full-magnitude motions (every component +-1: straight down and diagonally across)
    at the highest observed point, where a press squeezes the object out from under the
    finger: no divergence."""
    env = lightest_env
    obs, _ = env.reset(seed=100 + heading, options={"scale": min(SCALE_FACTORS)})
    sx, sy = ((1, 1), (1, -1), (-1, 1), (-1, -1))[heading]
    for _ in range(3):
        n = int(obs["mask"].sum())
        top = int(np.argmax(obs["points"][:n, 2]))
        obs, _, terminated, _, info = env.step({"location": top, "motion": np.array([sx, sy, -1.0], np.float32)})
        assert "physics_error" not in info, info["physics_error"]
        if terminated:
            break
