"""The paper setting on one GPU, measured in minutes: one prepared command that brings back every
figure at once, as a JSON file in the folder given.

    python benchmarks/gpu_check.py --out gpu_check/                  # on a machine with a GPU (<= 8 min)
    python benchmarks/gpu_check.py --device cpu --tiny --out /tmp/g   # the same script at toy sizes (CI)

What it measures, in this order (each section is written to the JSON as soon as it is done, so a
run cut short still brings back what it finished):
1. ``versions``: device name, driver, torch and CUDA versions, CPU cores.
2. ``updates``: for each point-cloud agent, the paper preset's gradient updates/s on the device
   (the agent's own training loop, ``benchmarks/agent_speed.py``'s measurement) in float32, with
   TF32 matrix products, and with bf16 autocast; A/B in one process, the median of ``--repeats``.
   ``backbone_compile``: the PointNet++ backbone's forward + backward, eager against
   ``torch.compile`` (medians), to say whether compiling would help.
3. ``env``: env steps/s of ``PoseAlign6D-v0`` with 1, 8 and 16 ``AsyncVectorEnv`` workers
   (random valid pokes), on the machine's CPU cores.
4. ``training``: a timed paper-setting run of ``agents/diff_hysac.py`` with 16 envs (the agent's
   own command, stopped after ``--train-seconds``): env steps/s and updates/s as the run measures
   them apart, which side bounds the run, and the projected wall time of 200k env steps
   (200k / env rate + 400k / update rate: the loop steps the envs, then does its updates).
5. ``memory``: peak GPU memory of the update measurements.
6. ``determinism``: two runs of one seed give the same first losses (deterministic algorithms
   on), or the kernels that warned that they have no deterministic implementation.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import HYBRID_AGENTS, ROOT, in_scratch_folder, load_agent


def versions(device: torch.device) -> dict:
    out = {
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "cudnn": torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else None,
        "device": str(device),
        "cpu": platform.processor() or platform.machine(),
        "cpu_cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        out.update(gpu=props.name, gpu_memory_gb=round(props.total_memory / 2**30, 1))
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            query = ["nvidia-smi", "--query-gpu=driver_version,name", "--format=csv,noheader"]
            out["driver"] = subprocess.run(query, capture_output=True, text=True, timeout=20).stdout.strip()
    return out


@contextlib.contextmanager
def tf32(enabled: bool):
    """TF32 matrix products and convolutions (float32 storage, 10-bit mantissa products)."""
    old = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = enabled
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = old


def agent_run(agent, device: torch.device, size: dict, **overrides) -> dict:
    """A short run of the agent's own training loop on the cube task in a scratch folder: a
    warm-up of 2 batches, then 4 env steps with ``updates / 4`` updates each; its own figures."""
    updates = overrides.pop("updates")
    batch = size["batch"]
    args = dataclasses.replace(
        agent.Args(),
        env_id="PoseAlignCubePlanar-v0",
        net=size["net"],
        num_points=size["points"],
        batch_size=batch,
        learning_starts=2 * batch,
        total_timesteps=2 * batch + 4,
        utd=updates / 4,
        buffer_size=10_000,
        eval_every=0,
        eval_episodes=1,
        cuda=device.type == "cuda",
        torch_threads=1 if device.type == "cpu" else 0,  # on a CPU the envs need a core too
        **overrides,
    )
    with in_scratch_folder(), contextlib.redirect_stdout(io.StringIO()):
        return agent.train(args)


def update_speeds(agents: list[str], device: torch.device, size: dict, updates: int, repeats: int) -> list[dict]:
    rows = []
    for name in agents:
        agent = load_agent(name)
        for precision in ("fp32", "tf32", "bf16"):
            rates = []
            for _ in range(repeats):
                with tf32(precision == "tf32"):
                    rates.append(agent_run(agent, device, size, updates=updates, bf16=precision == "bf16")["updates_per_second"])
            rows.append({"agent": name, "precision": precision, "updates_per_s": statistics.median(rates),
                         "all": [round(r, 3) for r in rates]})  # fmt: skip
            print(f"  {name:16s} {precision}: {rows[-1]['updates_per_s']:.2f} updates/s", flush=True)
    return rows


def backbone_compile(device: torch.device, size: dict, repeats: int) -> dict:
    """Forward + backward of one backbone on a batch, eager against torch.compile, ms (medians)."""
    from nonprehensile_rl.pointnet import Backbone, cloud_geometry

    n, batch = size["points"], size["batch"]
    torch.manual_seed(0)
    points = torch.rand(batch, 2 * n, 3, device=device) * 0.3
    flow = torch.zeros_like(points)
    flow[:, :n] = torch.randn(batch, n, 3, device=device) * 0.05
    geo = cloud_geometry(points, n, size["net"])
    out = {}
    for label in ("eager", "compiled"):
        net = Backbone(size["net"], n).to(device)
        fn = net if label == "eager" else torch.compile(net)
        times = []
        try:
            for i in range(repeats + 2):  # the first two: compilation and warm-up
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                t0 = time.perf_counter()
                fn(points, flow, geo).square().sum().backward()
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                if i >= 2:
                    times.append(1000 * (time.perf_counter() - t0))
            out[f"{label}_ms"] = statistics.median(times)
        except Exception as err:  # a backend that cannot compile this graph: say so, go on
            out[f"{label}_error"] = f"{type(err).__name__}: {str(err)[:300]}"
    return out


def env_rates(workers: list[int], steps: int, points: int, resolution: int) -> list[dict]:
    import gymnasium as gym

    import nonprehensile_gym  # noqa: F401

    rows = []
    for k in workers:
        fns = [lambda: gym.make("PoseAlign6D-v0", num_points=points, camera_resolution=resolution)] * k
        envs = gym.vector.AsyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
        rng = np.random.default_rng(0)
        envs.reset(seed=0)
        t0, done = time.perf_counter(), 0
        while done < steps:
            action = {"location": rng.integers(0, points, k), "motion": rng.uniform(-1, 1, (k, 3)).astype(np.float32)}
            envs.step(action)
            done += k
        rate = done / (time.perf_counter() - t0)
        envs.close()
        rows.append({"workers": k, "env_steps_per_s": rate})
        print(f"  {k:2d} workers: {rate:.1f} env steps/s", flush=True)
    return rows


def training_probe(agent: str, num_envs: int, seconds: float, device: torch.device, extra: list[str]) -> dict:
    """The agent's own paper-setting command with ``num_envs`` envs, stopped after ``seconds``;
    its rates from the line it prints at the 50th update and from its TensorBoard charts."""
    import tempfile

    cmd = [sys.executable, str(ROOT / "agents" / f"{agent}.py"), "--num-envs", str(num_envs), "--seed", "1",
           "--buffer-size", "200000", *([] if device.type == "cuda" else ["--no-cuda"]), *extra]  # fmt: skip
    with tempfile.TemporaryDirectory() as scratch:
        try:
            proc = subprocess.run(cmd, cwd=scratch, capture_output=True, text=True, timeout=seconds)
            text = proc.stdout + proc.stderr
        except subprocess.TimeoutExpired as err:
            text = (err.stdout or b"").decode(errors="replace") + (err.stderr or b"").decode(errors="replace")
        charts = _charts(Path(scratch) / "runs")
    found = re.findall(r"([\d.]+) env steps/s, ([\d.]+) updates/s", text)
    out = {"command": " ".join(cmd[1:]), "seconds": seconds, **charts}
    if found:
        env_rate, ups = map(float, found[-1])
        out.update(env_steps_per_s=env_rate, updates_per_s=ups)
    else:
        out["note"] = "the run did not reach its 50th update in the time given: warm-up only"
        env_rate, ups = charts.get("sps"), None
    utd = 2.0
    for flag in ("--utd",):
        if flag in extra:
            utd = float(extra[extra.index(flag) + 1])
    if env_rate and ups:
        env_h, update_h = 200_000 / env_rate / 3600, utd * 200_000 / ups / 3600
        out.update(projected_200k_h=env_h + update_h, env_share=env_h / (env_h + update_h),
                   bottleneck="envs" if env_h > update_h else "learner")  # fmt: skip
    out["tail"] = text[-1500:]
    return out


def _charts(runs: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = {}
    for events in runs.glob("*/events.out.tfevents.*"):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        for tag, key in (("charts/SPS", "sps"), ("charts/updates_per_second", "charts_updates_per_s")):
            if tag in acc.Tags()["scalars"]:
                out[key] = acc.Scalars(tag)[-1].value
                out[key + "_at_step"] = acc.Scalars(tag)[-1].step
    return out


def determinism(agent_name: str, device: torch.device, size: dict, updates: int) -> dict:
    """Two runs of seed 1: identical losses? And the kernels that warned (no deterministic kernel)."""
    agent = load_agent(agent_name)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = agent_run(agent, device, size, updates=updates)["losses"]
        second = agent_run(agent, device, size, updates=updates)["losses"]
    kernels = sorted({str(w.message).split(" does not have")[0][:200] for w in caught
                      if "deterministic" in str(w.message)})  # fmt: skip
    differ = next((i for i, (a, b) in enumerate(zip(first, second)) if a != b), None)
    return {"agent": agent_name, "updates": len(first), "identical": first == second,
            "first_difference_at_update": differ, "nondeterministic_kernels": kernels,
            "first_losses": first[:3]}  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for gpu_check.json")
    p.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    p.add_argument("--tiny", action="store_true", help="toy sizes (the CI check of this script)")
    p.add_argument("--agents", nargs="+", default=list(HYBRID_AGENTS), choices=list(HYBRID_AGENTS))
    p.add_argument("--updates", type=int, default=80, help="timed updates per configuration")
    p.add_argument("--repeats", type=int, default=1, help="measurements per configuration (the median is kept)")
    p.add_argument("--workers", nargs="+", type=int, default=[1, 8, 16])
    p.add_argument("--env-steps", type=int, default=160, help="env steps per worker count")
    p.add_argument("--train-seconds", type=float, default=150.0)
    p.add_argument("--train-envs", type=int, default=16)
    p.add_argument("--sections", nargs="+", default=["versions", "updates", "env", "training", "determinism"],
                   choices=["versions", "updates", "env", "training", "determinism"])  # fmt: skip
    a = p.parse_args(argv)
    if a.device == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: no CUDA device here (use --device cpu --tiny for the toy check)")
    device = torch.device(a.device)
    size = {"net": "paper", "points": 400, "batch": 64}
    points, resolution, extra = 400, 128, []
    if a.tiny:
        size = {"net": "tiny", "points": 32, "batch": 16}
        points, resolution = 32, 64
        a.updates, a.repeats = min(a.updates, 8), min(a.repeats, 1)
        a.workers, a.env_steps = [w for w in a.workers if w <= 2] or [1], min(a.env_steps, 8)
        a.agents, a.train_envs, a.train_seconds = a.agents[:2], min(a.train_envs, 2), min(a.train_seconds, 120.0)
        extra = ["--preset", "cpu", "--num-points", "32", "--camera-resolution", "64", "--learning-starts", "40",
                 "--total-timesteps", "120", "--batch-size", "16", "--utd", "1", "--log-every", "10",
                 "--eval-every", "0", "--eval-episodes", "1"]  # fmt: skip
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / "gpu_check.json"
    report: dict = {"setting": {**size, "tiny": a.tiny, "agents": a.agents}}

    def save():
        path.write_text(json.dumps(report, indent=1, default=str) + "\n")

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    for section in a.sections:
        t0 = time.perf_counter()
        print(f"{section} ...", flush=True)
        if section == "versions":
            report["versions"] = versions(device)
        elif section == "updates":
            report["updates"] = update_speeds(a.agents, device, size, a.updates, a.repeats)
            report["backbone_compile"] = backbone_compile(device, size, max(3, a.repeats))
            if device.type == "cuda":
                report["memory"] = {"peak_allocated_gb": round(torch.cuda.max_memory_allocated(device) / 2**30, 2)}
        elif section == "env":
            report["env"] = env_rates(a.workers, a.env_steps, points, resolution)
        elif section == "training":
            report["training"] = training_probe("diff_hysac", a.train_envs, a.train_seconds, device, extra)
        elif section == "determinism":
            report["determinism"] = determinism("hysac", device, size, max(8, a.updates // 4))
        report.setdefault("section_seconds", {})[section] = round(time.perf_counter() - t0, 1)
        save()
    print(f"wrote {path}")
    return report


if __name__ == "__main__":
    main()
