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
    rendering      RGB frames and videos; opengl: the renderer's context without a display
    reward         goal flow, success metric, reward
    geometry       rotation and pose maths
    config         TaskConfig: the task's options, one source of truth
    task           episodes: randomisation, goals, observation, reward, termination
    env            the Gymnasium adapter; suite: the dm_env adapter
    policies       a scripted planar pusher, the privileged search planner
"""

from nonprehensile_gym.registration import ENV_IDS, register_envs

__version__ = "0.3.1"

register_envs()

_LAZY = {
    "suite": ("nonprehensile_gym.suite", None),
    "TaskConfig": ("nonprehensile_gym.config", "TaskConfig"),
    "PoseAlign6DEnv": ("nonprehensile_gym.env", "PoseAlign6DEnv"),
}


def __getattr__(name: str):
    # the simulator stack is imported on first use, so that `import nonprehensile_gym`
    # (which only registers the ids) stays cheap, yet `nonprehensile_gym.suite.load(...)`
    # works as written
    if name not in _LAZY:
        raise AttributeError(f"module 'nonprehensile_gym' has no attribute {name!r}")
    import importlib

    module_name, attribute = _LAZY[name]
    module = importlib.import_module(module_name)
    return module if attribute is None else getattr(module, attribute)


__all__ = ["ENV_IDS", "PoseAlign6DEnv", "TaskConfig", "register_envs", "suite", "__version__"]
