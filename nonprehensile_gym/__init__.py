"""nonprehensile-gym: a benchmark for non-prehensile 6D object pose alignment.

    import gymnasium as gym
    import nonprehensile_gym  # noqa: F401  (optional where the package is installed)
    env = gym.make("PoseAlign6D-v0")

Modules, in the direction data flows:
    objects        the object library (procedural44, cube, imported housekeep44, any folder)
    arena, gripper the bin and the floating gripper (PyMJCF)
    scene          arena + gripper + object, compiled once per (object, scale)
    physics        named accessors of a compiled scene's state
    primitive      the poke primitive
    observation    ray-cast depth cameras and point-cloud processing
    reward         goal flow, success metric, reward
    task           episodes: randomisation, goals, observation, reward
    env            the Gymnasium environment; suite: the dm_env environment
    policies       a scripted planar pusher
"""

import warnings

# dm_control probes GLFW at import; on a headless machine that only means "no window",
# which this package never needs (observations are ray-cast; rendering uses EGL/OSMesa)
warnings.filterwarnings("ignore", message=r".*DISPLAY environment variable is missing.*")

from nonprehensile_gym.registration import ENV_IDS, register_envs  # noqa: E402

__version__ = "0.1.0"

register_envs()

__all__ = ["ENV_IDS", "register_envs", "__version__"]
