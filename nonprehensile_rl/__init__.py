"""nonprehensile_rl: the support library of nonprehensile-gym's reference agents.

What the single-file agents in ``agents/`` share and that is no algorithm, as CleanRL's agents
import ``cleanrl_utils``:

- ``pointnet``: the point-cloud backbones (PointNet++ paper/small, PointNet tiny), their shared
  geometry, and the per-point ``Head``;
- ``blocks``: Mish and the sinusoidal embedding of the chain agents;
- ``buffer``: the compact replay buffer and the environment contract's storing rule;
- ``envs``: env factories (single and vector);
- ``evaluation``: evaluation per split, its table and its logging;
- ``cli``: the run arguments every agent shares, the presets, ``parse_args``;
- ``run``: ``Run``, the bookkeeping of one run (seeding, the loop's schedule, charts, progress,
  checkpoints and resume, the model file).

The algorithms (Args, actor and critic heads, update equations, training loop) stay in the agent
files. Requires torch (the project's ``agents`` extra).

This is the library of programs (agents, benchmarks, experiments), not of environments: importing
it, before MuJoCo, sets ``MUJOCO_GL`` to EGL or OSMesa on a Linux machine without a display where
it is unset (``nonprehensile_gym.opengl.prefer_headless_gl``), silently, so that their runs render
and dm_control's GLFW probe does not warn. ``nonprehensile_gym`` itself changes nothing at import.
"""

from nonprehensile_gym.opengl import prefer_headless_gl

prefer_headless_gl()
