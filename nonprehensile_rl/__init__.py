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
"""
