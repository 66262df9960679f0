"""The benchmarks a user runs: the environment, the objects, the primitive, the baselines, the agents' learning and speed."""
