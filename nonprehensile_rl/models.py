"""A trained model of an agent, loaded as the agent's own evaluation loads it: the agent's module,
the ``Args`` the file was written with, its actor (and critic) with the saved weights, and the
deterministic policy they act with. The one loader of the scripts, experiments and benchmarks.

    model = load_model("runs/<run>/hysac.cleanrl_model")
    policy = model.policy()                        # obs -> {"location", "motion"}
    gym.make(model.args.env_id, **env_kwargs(model.args))

Agents are the modules ``agents.<name>`` (``agents/<name>.py``): the editable install puts the
checkout on ``sys.path``.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

TD3_AGENTS = ("hacman", "hybrid_diff_td3", "hybrid_con_td3")
"""The agents whose location is the critic's argmax (their policy needs the critic)."""
SAC_AGENTS = ("hysac", "diff_hysac", "con_hysac")
"""The agents whose location is the actor's."""

ACTOR_FIELDS = ("diffusion_steps", "consistency_steps", "chain_noise", "min_std")
"""The Args fields an agent passes to its Actor after (net, N), in this order, where it has them."""


def agent_files() -> list[str]:
    """The agents of ``agents/``, by name."""
    agents = importlib.import_module("agents")
    return sorted(p.stem for p in Path(agents.__file__).parent.glob("*.py") if not p.stem.startswith("_"))


def load_agent(name: str, allowed: Sequence[str] | None = None) -> ModuleType:
    """The module ``agents.<name>``, imported as any module is: a second call is the same module.

    allowed: the agents the caller can handle (default: every agent file in ``agents/``); any other
    name is a ValueError that lists them.
    """
    allowed = agent_files() if allowed is None else allowed
    if name not in allowed:
        raise ValueError(f"agent: {name!r} is not one of {tuple(allowed)}")
    return importlib.import_module(f"agents.{name}")


def agent_of_model(path: str | Path, allowed: Sequence[str]) -> str:
    """The agent of a ``--save-model`` file ``{exp_name}.cleanrl_model``: the one of ``allowed`` that
    its name is, or starts with followed by ``_`` (an ``--exp-name`` such as ``diff_hysac_last_step``;
    the longest such name wins). Any other name is a ValueError that lists ``allowed``."""
    stem = Path(path).name.split(".")[0]
    for name in sorted(allowed, key=len, reverse=True):
        if stem == name or stem.startswith(name + "_"):
            return name
    raise ValueError(f"model: {Path(path).name} is not a model of {', '.join(allowed)} (its name starts with the agent's)")


def build_actor(module: ModuleType, args):
    """A freshly initialised actor of an agent, as its ``train()`` builds it: ``Actor(net, N)``,
    then the chain's steps and, for the SAC chains, the std floor (``ACTOR_FIELDS``)."""
    return module.Actor(args.net, args.num_points, *(getattr(args, f) for f in ACTOR_FIELDS if hasattr(args, f)))


def saved_args(module: ModuleType, path: str | Path):
    """The ``Args`` that a ``--save-model`` or checkpoint file of an agent was written with, by the
    agents' own rule, the one ``--load-model PATH --eval-only`` applies
    (``nonprehensile_rl.cli.with_saved_args``: the saved values, this version's defaults for fields
    the file lacks, unknown saved fields named and ignored)."""
    from nonprehensile_rl.cli import parse_args

    return parse_args(module.Args, ["--load-model", str(path), "--eval-only"])


@dataclass
class Model:
    """A loaded model: the agent's ``name`` and ``module``, the ``args`` it was trained with, its
    ``actor`` and, where the file holds one, its critic ``qf`` (both in eval mode, on the CPU)."""

    name: str
    module: ModuleType
    args: object
    actor: object
    qf: object | None

    def policy(self):
        """obs -> {"location": int, "motion": (3,) float32}: the action the agent's evaluation takes
        (deterministic: the TD3 agents' critic argmax and noise-free motion, the SAC agents' most
        probable location and mean motion)."""
        import torch

        from nonprehensile_rl.envs import to_tensor

        module, actor, qf, args = self.module, self.actor, self.qf, self.args
        if self.name in TD3_AGENTS and qf is None:
            raise ValueError(f"model: a {self.name} model needs its critic (qf) to act")

        @torch.no_grad()
        def act(obs: dict) -> dict:
            points, flow = to_tensor(obs, "cpu")
            if self.name in TD3_AGENTS:
                location, motion = module.act(actor, qf, points[None], flow[None], args, None)
            else:
                location, motion = module.act(actor, points[None], flow[None], args, deterministic=True)
            return {"location": int(location[0]), "motion": motion[0]}

        return act


def load_model(path: str | Path, allowed: Sequence[str] = TD3_AGENTS + SAC_AGENTS, threads: bool = True) -> Model:
    """The model of a ``--save-model`` file (its agent from the file name, ``agent_of_model``).
    threads: set torch's CPU threads to the run's ``--torch-threads``, as its evaluation ran."""
    import torch

    path = Path(path)
    name = agent_of_model(path, allowed)
    module = load_agent(name, allowed)
    args = saved_args(module, path)
    saved = torch.load(path, map_location="cpu", weights_only=False)
    if threads and args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    actor = build_actor(module, args)
    actor.load_state_dict(saved["actor"])
    qf = None
    if "qf" in saved and hasattr(module, "TwinCritic"):
        qf = module.TwinCritic(args.net, args.num_points)
        qf.load_state_dict(saved["qf"])
        qf.eval()
    return Model(name, module, args, actor.eval(), qf)
