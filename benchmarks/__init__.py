"""The benchmarks a user runs: the environment, the objects, the primitive, the baselines, the agents' learning and speed."""

import nonprehensile_rl  # noqa: F401  (programs: the headless OpenGL backend, chosen before MuJoCo is imported)
