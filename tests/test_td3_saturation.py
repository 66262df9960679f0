"""experiments/td3_saturation.py: it reads untrained tiny TD3 actors as unsaturated, an actor driven
past the bounds as saturated, and refuses models of other agents by name."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest
import torch
from conftest import load_agent, small_args

from experiments import td3_saturation
from nonprehensile_rl.cli import parse_args
from nonprehensile_rl.envs import env_kwargs


def save_untrained(name: str, folder: Path, saturate: bool = False) -> Path:
    """A --save-model file of an untrained tiny actor and critic; saturate: HybridDiff-TD3's noise
    predictor set to eps = -3 everywhere, which drives every motion axis towards +1."""
    agent = load_agent(name)
    args = small_args(agent)
    torch.manual_seed(0)
    steps = getattr(args, "diffusion_steps", None) or getattr(args, "consistency_steps", None)
    actor = agent.Actor(args.net, args.num_points, *([steps] if steps else []))
    if saturate:
        with torch.no_grad():
            actor.motion.out.weight.zero_()
            actor.motion.out.bias.fill_(-3.0)
    critic = agent.TwinCritic(args.net, args.num_points)
    path = folder / f"PoseAlignCubePlanar-v0__{name}__1__0" / f"{name}.cleanrl_model"
    path.parent.mkdir(parents=True)
    torch.save({"actor": actor.state_dict(), "qf": critic.state_dict(), "args": vars(args)}, path)
    return path


def test_untrained_actors_are_not_saturated_and_a_driven_one_is(tmp_path, capsys):
    for name in td3_saturation.AGENTS:
        policy, _ = td3_saturation.load_td3(save_untrained(name, tmp_path))
        env = gym.make(policy[2].env_id, **env_kwargs(policy[2]))
        got = td3_saturation.state_saturation(policy, env, 0, 8)
        env.close()
        assert got["saturated_all"] < 0.05, name
        assert 0.0 <= got["critic_inward"] <= 1.0, name
        if name != "hacman":
            assert got["start_spread"] > 0, name  # an untrained chain's start moves its motion
    driven, _ = td3_saturation.load_td3(save_untrained("hybrid_diff_td3", tmp_path / "driven", saturate=True))
    env = gym.make(driven[2].env_id, **env_kwargs(driven[2]))
    got = td3_saturation.state_saturation(driven, env, 0, 8)
    env.close()
    assert got["saturated_all"] == 1.0 and got["saturated_best"] == 1.0
    assert td3_saturation.main([str(save_untrained("hacman", tmp_path / "cli")), "--states", "1"]) == 0
    assert "at >= tanh(3)" in capsys.readouterr().out


def test_untrained_diffusion_chain_amplifies_its_random_start_into_the_corners():
    """The measured reason HybridDiff-TD3's first pokes are corner pokes: from a^K ~ N(0, I) an
    untrained chain (its noise predictor does not predict the noise yet) carries sign(a^K) to
    tanh(3) on many axes, while its deterministic a^K = 0 motion does not; the consistency
    sampler (c_skip(80) ~ 4e-5) has no such gain. --preset cpu networks, seed 1, one state."""
    got = {}
    for name in ("hybrid_diff_td3", "hybrid_con_td3"):
        module = load_agent(name)
        policy = td3_saturation.build_td3(name, module, parse_args(module.Args, ["--preset", "cpu"]), seed=1)
        env = gym.make(policy[2].env_id, **env_kwargs(policy[2]))
        got[name] = td3_saturation.state_saturation(policy, env, 0, 16)
        env.close()
    assert got["hybrid_diff_td3"]["saturated_all"] < 0.05
    assert got["hybrid_diff_td3"]["sampled_saturated"] > 0.3 and got["hybrid_diff_td3"]["start_spread"] > 0.5
    assert got["hybrid_con_td3"]["sampled_saturated"] < 0.05 and got["hybrid_con_td3"]["start_spread"] < 0.3


def test_refuses_other_agents_models(tmp_path):
    path = tmp_path / "PoseAlignCubePlanar-v0__hysac__1__0" / "hysac.cleanrl_model"
    path.parent.mkdir()
    torch.save({"actor": {}, "args": {}}, path)
    with pytest.raises(ValueError, match="hacman / hybrid_diff_td3 / hybrid_con_td3"):
        td3_saturation.main([str(path)])
