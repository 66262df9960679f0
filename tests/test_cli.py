"""The agents' command line (nonprehensile_rl.cli): every agent's flags, the presets, bf16 only
where the CPU computes it, and a saved run's arguments as the defaults of a resume."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from conftest import load_agent, small_args

from nonprehensile_rl.cli import native_bf16, parse_args

HYBRID_AGENTS = ["hacman", "hysac", "diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3"]


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_help_lists_the_issue_fields_and_cpu_preset_overrides(name, capsys):
    agent = load_agent(name)
    fields = {f.name for f in dataclasses.fields(agent.Args)}
    required = [
        "exp_name",
        "seed",
        "torch_deterministic",
        "cuda",
        "track",
        "wandb_project_name",
        "wandb_entity",
        "capture_video",
        "env_id",
        "total_timesteps",
        "num_envs",
        "buffer_size",
        "gamma",
        "tau",
        "batch_size",
        "learning_starts",
        "policy_lr",
        "q_lr",
        "policy_frequency",
        "target_network_frequency",
        "utd",
        "net",
        "num_points",
        "object_set",
        "eval_every",
        "eval_episodes",
        "save_model",
        "checkpoint_every",
        "resume",
        "load_model",
        "eval_only",
    ]
    assert set(required) <= fields
    paper = parse_args(agent.Args, [])
    assert (
        paper.policy_lr,
        paper.batch_size,
        paper.gamma,
        paper.tau,
        paper.buffer_size,
        paper.utd,
        paper.learning_starts,
        paper.num_points,
        paper.env_id,
    ) == (1e-4, 64, 0.99, 0.005, 1_000_000, 2.0, 10_000, 400, "PoseAlign6D-v0")
    cpu = parse_args(agent.Args, ["--preset", "cpu", "--utd", "1.0"])
    assert cpu.net == "tiny" and cpu.num_points == 200 and cpu.utd == 1.0
    with pytest.raises(SystemExit) as exit_info:
        parse_args(agent.Args, ["--help"])
    assert exit_info.value.code == 0
    shown = capsys.readouterr().out
    missing = [f for f in required if f"--{f.replace('_', '-')}" not in shown]
    assert not missing, f"--help does not list {missing}"
    for bad in (["--preset", "gpu"], ["--preset=gpu"], ["--preset"]):  # a clear error, not a KeyError
        with pytest.raises(SystemExit, match="--preset must be one of paper, cpu"):
            parse_args(agent.Args, bad)



def x86_cpu_flags() -> set[str] | None:
    """The CPU's feature flags from /proc/cpuinfo (Linux on x86), or None where there are none."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return None
    flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), None)
    return set(flags) if flags else None



@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_the_cpu_preset_uses_bf16_only_where_the_cpu_computes_it(name):
    """Emulated bf16 autocast is ~10x slower than float32 (native_bf16's docstring: an AVX2-only AMD
    EPYC), so the CPU preset asks for it only where the CPU computes bf16: checked against the CPU's
    own flags, not PyTorch's judgement. oneDNN's bf16 needs avx512_core (AVX512 F, BW, VL, DQ; AMX
    CPUs have it) or AVX-NE-CONVERT. An explicit flag still wins."""
    flags = x86_cpu_flags()
    if flags is None:
        pytest.skip("no x86 flags in /proc/cpuinfo to check against")
    native = {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= flags or "avx_ne_convert" in flags
    agent = load_agent(name)
    assert native_bf16() == native
    assert parse_args(agent.Args, ["--preset", "cpu"]).bf16 == native
    assert parse_args(agent.Args, ["--preset", "cpu", "--no-bf16"]).bf16 is False
    assert parse_args(agent.Args, ["--preset", "cpu", "--bf16"]).bf16 is True



@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_saved_arguments_are_the_defaults_of_load_model_and_resume(name, tmp_path):
    """`--load-model PATH --eval-only` of a `--preset cpu` model must build the model's network on
    the model's task (not the paper net on PoseAlign6D-v0, which would not even load the weights);
    a flag given on the command line still overrides the saved value."""
    agent = load_agent(name)
    saved = small_args(agent, num_points=48, eval_episodes=3, seed=5)
    path = tmp_path / "model.cleanrl_model"
    torch.save({"args": vars(saved)}, path)
    args = parse_args(agent.Args, ["--load-model", str(path), "--eval-only", "--eval-episodes", "7", "--save-model"])
    assert (args.net, args.num_points, args.env_id, args.seed) == ("tiny", 48, "PoseAlignCubePlanar-v0", 5)
    assert (args.eval_episodes, args.save_model, args.eval_only) == (7, True, True)  # given: kept
    assert args.load_model == str(path) and args.resume is None
    checkpoint = tmp_path / "checkpoint.pt"  # a checkpoint also holds the envs' snapshots
    torch.save({"args": vars(saved), "env_snapshots": []}, checkpoint)
    args = parse_args(agent.Args, ["--resume", str(checkpoint), "--total-timesteps", "999"])
    assert (args.resume, args.total_timesteps, args.num_points, args.utd) == (str(checkpoint), 999, 48, saved.utd)
    args = parse_args(agent.Args, ["--load-model", str(path), "--preset", "paper"])  # the saved values stay
    assert (args.preset, args.net, args.num_points) == (saved.preset, "tiny", 48)
    assert parse_args(agent.Args, ["--net", "small"]).num_points == agent.Args().num_points  # nothing saved


# ---------------------------------------------------------------------- the agent contract
LIBRARY_READERS = {  # module -> the functions of it that Run hands its arguments to (None: all of it)
    "nonprehensile_rl/run.py": None,
    "nonprehensile_rl/envs.py": None,
    "nonprehensile_rl/evaluation.py": None,
    "nonprehensile_rl/buffer.py": {"fit_buffer_size"},
}


def _argument_reads(path: Path, functions: set[str] | None) -> set[str]:
    """Attributes read of ``args`` or ``self.args`` in a module (or in the named functions of it)."""
    import ast

    tree = ast.parse(path.read_text())
    roots = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name in functions] if functions else [tree]
    reads = set()
    for root in roots:
        for node in ast.walk(root):
            if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load):
                owner = node.value
                if (isinstance(owner, ast.Name) and owner.id == "args") or (
                    isinstance(owner, ast.Attribute) and owner.attr == "args"
                    and isinstance(owner.value, ast.Name) and owner.value.id == "self"
                ):
                    reads.add(node.attr)
    return reads


def test_run_args_declare_every_field_the_library_reads_and_every_field_a_preset_sets():
    from nonprehensile_rl.cli import PRESETS, RunArgs

    declared = {f.name for f in dataclasses.fields(RunArgs)}
    root = Path(__file__).resolve().parents[1]
    for module, functions in LIBRARY_READERS.items():
        reads = _argument_reads(root / module, functions)
        assert reads, module  # the scan sees the arguments read there
        assert reads <= declared, f"{module} reads arguments RunArgs does not declare: {sorted(reads - declared)}"
    for preset, values in PRESETS.items():
        assert set(values) <= declared, f"preset {preset} sets undeclared fields: {sorted(set(values) - declared)}"


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_an_agent_runs_on_run_args_with_its_algorithm_arguments_only(name):
    """An agent's Args declares its algorithm's arguments and its name; the run's are RunArgs'."""
    from nonprehensile_rl.cli import RunArgs

    agent, base = load_agent(name), {f.name for f in dataclasses.fields(RunArgs)}
    again = [k for k in agent.Args.__annotations__ if k in base and k != "exp_name"]
    assert not again, f"{name} declares RunArgs' fields again: {again}"


HELP_LIMIT = 200
"""Characters of a flag's help: what it does, in a sentence or two (the reasons: docs/agents.md)."""


@pytest.mark.parametrize("name", [*HYBRID_AGENTS, "diffsac"])
def test_every_flag_help_is_a_sentence_or_two(name):
    import ast

    path = Path(load_agent(name).__file__)
    paths = [path, Path(__file__).resolve().parents[1] / "nonprehensile_rl" / "cli.py"]
    for source in paths:
        tree = ast.parse(source.read_text())
        for cls in (n for n in tree.body if isinstance(n, ast.ClassDef) and n.name in ("Args", "RunArgs")):
            helps = [(a.target.id, b.value.value) for a, b in zip(cls.body, cls.body[1:])
                     if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)]  # fmt: skip
            assert helps, source
            long = {field: len(text) for field, text in helps if len(text) > HELP_LIMIT}
            assert not long, f"{source.name}: help over {HELP_LIMIT} characters: {long}"
