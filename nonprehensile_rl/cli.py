"""The agents' command line: the run arguments every agent shares, the two presets (the paper's
setting and the CPU-sized one), and how a saved run's arguments become the defaults of a resume.

Each agent's ``Args`` subclasses ``RunArgs`` with the arguments of its algorithm (CleanRL's
"Algorithm specific arguments"); ``parse_args(Args)`` is its tyro CLI.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from dataclasses import dataclass
from typing import Literal

import torch
import tyro


@dataclass
class RunArgs:
    """Every argument ``Run`` reads (the contract between an agent and the library): the task and
    its schedule, the network, seeding, tracking, the observation, the evaluation and checkpoint
    schedule, the learner's threads and precision. An agent's ``Args`` adds its algorithm's
    arguments and may change these defaults; a preset sets only these fields (tests/test_cli.py)."""

    exp_name: str = "run"
    """the name of this experiment (an agent's: its file name)"""
    env_id: str = "PoseAlign6D-v0"
    """the id of the environment (one of nonprehensile_gym.ENV_IDS)"""
    total_timesteps: int = 200_000
    """total env steps of the experiment (all envs together)"""
    num_envs: int = 1
    """the number of parallel envs (AsyncVectorEnv when > 1)"""
    buffer_size: int = 1_000_000
    """the replay memory buffer size, transitions (shrunk with a message if it cannot fit in RAM)"""
    batch_size: int = 64
    """the batch size of sample from the replay memory"""
    learning_starts: int = 10_000
    """env steps of uniformly random actions before learning starts"""
    utd: float = 2.0
    """gradient updates per env transition"""
    net: Literal["paper", "small", "tiny"] = "paper"
    """network preset: paper (PointNet++, 128-d), small (a quarter of the widths), tiny (PointNet)"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True` and deterministic algorithms"""
    cuda: bool = True
    """if toggled, cuda will be enabled when available"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases"""
    wandb_project_name: str = "nonprehensile-gym"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """whether to capture videos of the agent performances (check out `videos` folder)"""
    preset: Literal["paper", "cpu"] = "paper"
    """paper: the paper's setting (a GPU); cpu: the CPU-sized setting (see README); flags given after it override it"""
    object_set: str | None = None
    """object set (procedural44, housekeep44 or a folder); None: the env id's own"""
    num_points: int = 400
    """object points (and as many background points) per observation"""
    camera_resolution: int = 128
    """pixels per side of each depth camera"""
    eval_every: int = 10_000
    """evaluate the policy (--eval-mode: deterministic by default) every this many env steps (0: only at the end)"""
    eval_episodes: int = 20
    """evaluation episodes per split, spread over its objects one by one"""
    save_model: bool = True
    """save the final model into `runs/{run_name}` (--no-save-model: do not)"""
    checkpoint_every: int = 0
    """write a resumable checkpoint every this many env steps (0: only when stopped by SIGINT or SIGTERM)"""
    checkpoint_buffer: bool = True
    """include the replay buffer in checkpoints (needed for a resume identical to the uninterrupted run)"""
    resume: str | None = None
    """path of a checkpoint to continue a stopped run from"""
    load_model: str | None = None
    """path of a saved model (or checkpoint) to load the networks from"""
    eval_only: bool = False
    """with --load-model: only evaluate and print a table row per split"""
    eval_mode: Literal["deterministic", "stochastic"] = "deterministic"
    """the evaluated policy: deterministic (most probable location, mean or noise-free motion) or stochastic (the policy as it explores, seeded per episode)"""
    eval_protocol: str | None = None
    """evaluate on the episodes of this protocol file ({"episodes": {split: [[object, seed], ...]}}) instead of eval_episodes per split"""
    eval_out: str | None = None
    """with --eval-only: write every episode's result (JSON) to this path"""
    log_every: int = 100
    """write losses to TensorBoard every this many gradient updates"""
    torch_threads: int = 0
    """torch CPU threads (0: torch's default; 1 is faster on a busy 2-core machine)"""
    bf16: bool = False
    """bf16 autocast of the hidden layers (outputs stay float32); the CPU preset: where native_bf16()"""


def native_bf16() -> bool:
    """Whether this CPU computes bf16 matmuls natively, as oneDNN judges it (x86: AVX512 or AMX;
    arm: BF16): only there is bf16 autocast faster than float32. Elsewhere PyTorch emulates it,
    about ten times slower than float32 (docs/design.md has the measurements)."""
    try:
        return torch.backends.mkldnn.is_available() and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a build without the check: float32, the safe side
        return False


PRESETS = {
    "paper": {},
    # CPU-sized (2 cores: env and learner); torch_threads 1: with the env on the other core, more
    # threads are slower; bf16 only where the CPU has it (native_bf16); docs/design.md
    "cpu": {
        "net": "tiny",
        "num_points": 200,
        "utd": 0.5,
        "total_timesteps": 50_000,
        "learning_starts": 2_000,
        "buffer_size": 100_000,
        "eval_every": 5_000,
        "eval_episodes": 20,
        "env_id": "PoseAlignCubePlanar-v0",
        "torch_threads": 1,
        "bf16": native_bf16(),
    },
}


def parse_args(Args: type, argv: list[str] | None = None):
    """tyro CLI of an agent's ``Args`` whose defaults are the chosen preset's, so that any flag
    still overrides it; with --resume or --load-model the saved run's arguments (``with_saved_args``)."""
    argv = sys.argv[1:] if argv is None else argv
    preset = "paper"
    for i, a in enumerate(argv):
        if a == "--preset" or a.startswith("--preset="):
            preset = a.split("=", 1)[1] if "=" in a else (argv[i + 1] if i + 1 < len(argv) else "")
    if preset not in PRESETS:  # read before tyro parses: its defaults depend on it
        raise SystemExit(f"error: --preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    args = tyro.cli(Args, args=argv, default=dataclasses.replace(Args(), preset=preset, **PRESETS[preset]))
    args = with_saved_args(args, argv)
    check_args(args)
    return args


def check_args(args) -> None:
    """Stop with a one-line error, before anything is made, where ``--env-id`` is not a benchmark id or
    ``--object-set`` is neither an installed set nor a folder."""
    import nonprehensile_gym
    from nonprehensile_gym.objects import available_sets

    if args.env_id not in nonprehensile_gym.ENV_IDS:
        raise SystemExit(f"error: --env-id: unknown id {args.env_id!r}; allowed: {', '.join(nonprehensile_gym.ENV_IDS)}")
    sets = available_sets()
    if args.object_set is not None and args.object_set not in sets and not os.path.isdir(args.object_set):
        raise SystemExit(f"error: --object-set: {args.object_set!r} is neither a folder nor one of the installed "
                         f"sets {', '.join(sets)}")  # fmt: skip


def main(train, Args: type) -> None:
    """An agent's entry point, ``train(parse_args(Args))``. SIGINT and SIGTERM during training end the
    run with a checkpoint (``Run``); a Ctrl-C before the training loop or after it (the envs'
    start, the final evaluation) ends it with one line instead of a traceback."""
    try:
        train(parse_args(Args))
    except KeyboardInterrupt:
        print("interrupted outside the training loop: stopped; nothing written since the last checkpoint",
              file=sys.stderr)  # fmt: skip
        raise SystemExit(130) from None


def with_saved_args(args, argv: list[str]):
    """--resume and --load-model: the saved run's arguments become the defaults, so that the network,
    the task and the buffer are the ones the file was written with (a bare `--load-model PATH
    --eval-only` of a `--preset cpu` model builds the tiny net on the cube task, not the paper's on
    PoseAlign6D-v0). A flag given on the command line still overrides its saved value (e.g.
    `--eval-episodes 50`, or another `--env-id` to measure transfer); a `--preset` does not: the
    saved preset and the saved values of the fields it sets are kept."""
    path = args.resume or args.load_model
    if path is None:
        return args
    if not os.path.isfile(path):
        raise SystemExit(f"error: --resume/--load-model: no file at {path}")
    file = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    if args.resume and "env_snapshots" not in file:
        raise SystemExit(f"error: --resume: {path} is not a checkpoint this version resumes (no env snapshots)")
    saved = file["args"]
    fields = {f.name for f in dataclasses.fields(args)}
    given = {"resume", "load_model", "eval_only"}
    for a in argv:
        if a.startswith("--"):
            name = a[2:].split("=", 1)[0].replace("-", "_")
            given.add(name[3:] if name.startswith("no_") and name[3:] in fields else name)
    given.discard("preset")  # the saved preset names the saved values
    if unknown := sorted(set(saved) - fields):
        print(f"{path}: saved arguments this version does not have, ignored: {unknown}")
    return dataclasses.replace(args, **{k: v for k, v in saved.items() if k in fields and k not in given})
