"""Evaluation of a hybrid policy per split of the object set, its table, and its logging."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from nonprehensile_gym.geometry import final_tilt_deg
from nonprehensile_gym.objects import load_object_set
from nonprehensile_gym.policies import POLICY_STREAM
from nonprehensile_gym.registration import ENV_IDS
from nonprehensile_rl.envs import env_kwargs, to_tensor

SPLITS = ("train", "unseen_instance", "unseen_category")

Policy = Callable
"""policy(points (1, 2N, 3), flow (1, 2N, 3) tensors, rng) -> (location (1,), motion (1, 3)) arrays;
rng None: the deterministic policy; a numpy Generator: the stochastic one (torch's generator is
seeded too, in a forked state)."""


def read_protocol(path: str | Path) -> dict[str, list[tuple[str, int]]]:
    """An evaluation protocol file: JSON ``{"episodes": {split: [[object, reset seed], ...]}}``
    (as ``benchmarks/table1.py`` writes it), every row evaluated as given."""
    book = json.loads(Path(path).read_text())
    episodes = book.get("episodes")
    if not isinstance(episodes, dict) or not set(episodes) <= set(SPLITS):
        raise ValueError(f"--eval-protocol: {path} must hold {{'episodes': {{split: [[object, seed], ...]}}}} "
                         f"with splits among {SPLITS}")  # fmt: skip
    return {split: [(str(name), int(seed)) for name, seed in rows] for split, rows in episodes.items()}


# POLICY_STREAM (nonprehensile_gym.policies, whose scripted evaluation draws from the same branch) is
# the spawn key of an episode's policy stream: the env draws from SeedSequence(seed) (Gymnasium's
# reset(seed=seed)), the policy from SeedSequence(seed, spawn_key=(POLICY_STREAM,)), a branch that
# shares no bits with it.
POLICY_STREAMS = "SeedSequence(reset seed, spawn_key=(1,)).spawn(2): numpy, torch"
"""The rule ``policy_streams`` applies, recorded with every evaluation that draws from it: an
evaluation made under another rule is not reused."""
COUPLED_STREAMS = "coupled: numpy default_rng(reset seed), the env's own stream; torch manual_seed(reset seed)"
"""The rule before ``policy_streams``, as the ledgers name the evaluations made under it: the policy's
numpy generator replayed the env's draws (HACMan's epsilon draw was the env's scale draw)."""


def policy_streams(seed: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """(numpy's, torch's) seed sequences of a policy in the episode reset with ``seed``: the two
    children of the episode's policy branch (``POLICY_STREAM``), independent of the env's stream and
    of each other. ``np.random.default_rng(numpy's)`` is the policy's generator (the agents', the
    scripted pusher's, the planner's); ``torch_seed(torch's)`` seeds torch's."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer (an episode's reset seed), got {seed!r}")
    numpy_seq, torch_seq = np.random.SeedSequence(int(seed), spawn_key=(POLICY_STREAM,)).spawn(2)
    return numpy_seq, torch_seq


def torch_seed(seq: np.random.SeedSequence) -> int:
    """A 64-bit seed for ``torch.manual_seed`` from a seed sequence."""
    return int(seq.generate_state(1, np.uint64)[0])


EVAL_SEED_BASE = 100_000  # evaluation episode ep resets with EVAL_SEED_BASE + ep: apart from training's seeds


def block_episodes(objects, episodes: int) -> dict[str, list[tuple[str, int]]]:
    """The agents' periodic evaluation: ``episodes`` per split spread evenly over its objects, in
    blocks, episode ``ep`` reset with seed EVAL_SEED_BASE + ep; splits without objects are left out."""
    out = {}
    for split in SPLITS:
        names = objects.names(split)
        if names:
            out[split] = [(names[ep * len(names) // episodes], EVAL_SEED_BASE + ep) for ep in range(episodes)]
    return out


def evaluate(
    policy: Policy, args, device, eval_envs: dict, modules: Sequence = (), episodes: dict | None = None,
    stochastic: bool = False,
) -> dict:
    """``policy`` on each split, object by object through ``reset(seed, options={"object": ...})``:
    the episodes of ``block_episodes`` (``args.eval_episodes`` per split), or the given ones
    ({split: [(object, seed), ...]}, e.g. ``read_protocol``). ``eval_envs`` caches the envs between
    calls; ``modules`` (the networks) are put in eval mode meanwhile. ``stochastic``: the policy as
    it explores, each episode with its own generators from its reset seed's policy branch
    (``policy_streams``: numpy's passed to the policy, torch's in a forked state), never the env's
    stream, so that an evaluation is reproducible, its draws are independent of the episode's, and
    the training run's generators are left as they were. Returns {split: {"success":
    [...], "distance": [...] (m), "objects": [...], "seeds": [...], "pokes": [...], "invalid_pokes":
    [...], "final_tilt_deg": [...], "physics_error": [...]}}, one entry per episode (invalid pokes:
    pokes whose pre-contact pose was in collision or unreachable; final_tilt_deg: the angle between
    the object's up direction and the goal's at the end, both in the object frame, deg (``tilt_angle``:
    which face it was left on, whatever its yaw); physics_error: the env's message when the simulation
    diverged and ended the episode, else "", so that a failure of the physics is never counted as
    the policy's silently, and its final distance, read from the broken state, can be set aside)."""
    ids = ENV_IDS[args.env_id]
    set_name = args.object_set or ids.get("object_set", "procedural44")
    if episodes is None:
        episodes = block_episodes(load_object_set(set_name), args.eval_episodes)
    results = {}
    for m in modules:
        m.eval()
    for split, rows in episodes.items():
        res = results[split] = {
            key: []
            for key in ("success", "distance", "objects", "seeds", "pokes", "invalid_pokes", "final_tilt_deg", "physics_error")
        }
        for name, seed in rows:
            env = eval_envs.get(split)
            if env is None:
                env = eval_envs[split] = gym.make(args.env_id, **env_kwargs(args, split))
            obs, info = env.reset(seed=seed, options={"object": name})
            if info.get("object") != name:  # the env ignores reset options: one env per object instead
                key = (split, name)
                if key not in eval_envs:
                    eval_envs[key] = gym.make(args.env_id, objects=[name], **env_kwargs(args, split))
                env = eval_envs[key]
                obs, info = env.reset(seed=seed)
            done, pokes, invalid = False, 0, 0
            rng, torch_seq = None, None
            if stochastic:
                numpy_seq, torch_seq = policy_streams(seed)
                rng = np.random.default_rng(numpy_seq)
            devices = [device] if torch.device(device).type == "cuda" else []
            with torch.random.fork_rng(devices=devices, enabled=stochastic):
                if stochastic:
                    torch.manual_seed(torch_seed(torch_seq))
                while not done:
                    points, flow = to_tensor(obs, device)
                    location, motion = policy(points[None], flow[None], rng)
                    obs, _, terminated, truncated, info = env.step({"location": int(location[0]), "motion": motion[0]})
                    done = terminated or truncated
                    pokes += 1
                    invalid += not info.get("poke_valid", True)
            res["success"].append(float(info["is_success"]))
            res["distance"].append(float(info["distance"]))
            res["objects"].append(name)
            res["seeds"].append(seed)
            res["pokes"].append(pokes)
            res["invalid_pokes"].append(invalid)
            res["final_tilt_deg"].append(round(final_tilt_deg(info["object_pose"], info["goal_pose"]), 2))
            res["physics_error"].append(str(info.get("physics_error") or ""))
    for m in modules:
        m.train()
    return results


def print_eval_table(results: dict, header: str = ""):
    print(f"| {header:<24} | split           | success       | final distance (m) | episodes |")
    for split, r in results.items():
        s = np.array(r["success"])
        print(
            f"| {'':<24} | {split:<15} | {s.mean():.2f} +- {s.std():.2f} | {np.mean(r['distance']):.4f}"
            f"             | {len(s):>8} |"
        )


def log_eval(results: dict, writer, global_step: int) -> dict:
    """Success rate and mean final distance per split to TensorBoard (``eval/<split>_...``) and one
    printed line; returns ``results``."""
    for split, r in results.items():
        writer.add_scalar(f"eval/{split}_success_rate", np.mean(r["success"]), global_step)
        writer.add_scalar(f"eval/{split}_final_distance", np.mean(r["distance"]), global_step)
    print(
        f"eval at {global_step}: "
        + ", ".join(f"{s} {np.mean(r['success']):.2f} ({np.mean(r['distance']):.3f} m)" for s, r in results.items())
    )
    return results
