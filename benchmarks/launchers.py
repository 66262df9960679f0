"""Where the benchmarks' runs execute: a local pool of processes, or Ray tasks.

A job is one command, rebuilt every time it starts (``Job.command()``), so that a job started
again finds what its earlier attempt left behind: a learning run resumes from its newest
checkpoint, a finished one is not started at all. Both launchers run the same commands:

- ``local`` (the default): at most ``--jobs`` processes at once on this machine, each job started
  once (``benchmarks/learning.py``'s pool: a killed run is continued by running the command
  again);
- ``ray``: every job is a Ray task holding ``--cpus-per-run`` CPUs and ``--gpus-per-run`` GPUs
  (Ray gives the task's process its ``CUDA_VISIBLE_DEVICES``, which the job's process inherits);
  a task whose process dies (a non-zero exit, a kill, a lost worker) is retried up to
  ``--max-retries`` times, and the retry rebuilds the command inside the task, so that it resumes
  from the last checkpoint. Ray runs locally with ``ray.init(num_cpus=jobs * cpus_per_run)``, or
  joins a running cluster with ``--ray-address`` (e.g. ``auto`` or ``ray://host:10001``); on a
  cluster every node must see the checkout and the runs folder at the same paths (a shared file
  system), or a retry on another node would not find the checkpoint. Ray is an optional extra:
  ``pip install -e ".[ray]"`` (or ``pip install "ray>=2.9"``).

``launch(jobs, ...)`` runs them all and returns each job's exit status.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

LAUNCHERS = ("local", "ray")
RAY_INSTALL = 'pip install -e ".[ray]"   (or: pip install "ray>=2.9")'


class Job(Protocol):
    """What a launcher needs of a job."""

    name: str
    """e.g. 'PoseAlign6D-v0 hacman seed 1', in messages"""
    log: Path
    """the job's stdout and stderr are appended here"""
    cwd: Path | None
    """the working folder; None: a fresh temporary folder, removed afterwards"""

    def command(self) -> list[str] | None:
        """argv of the process to start now, or None when nothing is left to do."""

    def skip_note(self) -> str:
        """Why ``command()`` is None (printed)."""


@dataclass(frozen=True)
class CommandJob:
    """A job of one fixed command (a ``Job`` whose command needs no rebuilding)."""

    name: str
    argv: tuple[str, ...]
    log: Path
    cwd: Path | None = None

    def command(self) -> list[str]:
        return list(self.argv)

    def skip_note(self) -> str:
        return f"{self.name}: nothing to do"


def add_arguments(parser: argparse.ArgumentParser, jobs_help: str) -> None:
    """The launcher options that ``learning.py`` and ``table1.py`` share."""
    parser.add_argument("--launcher", default="local", choices=LAUNCHERS,
                        help="local: a pool of --jobs processes; ray: Ray tasks, retried from their checkpoint")
    parser.add_argument("--jobs", type=int, default=2, help=jobs_help)
    parser.add_argument("--cpus-per-run", type=float, default=1.0, help="ray: CPUs a run's task holds (default 1)")
    parser.add_argument("--gpus-per-run", type=float, default=0.0, help="ray: GPUs a run's task holds (default 0)")
    parser.add_argument("--ray-address", default=None,
                        help="ray: join this running cluster (e.g. auto) instead of starting a local Ray")
    parser.add_argument("--max-retries", type=int, default=3,
                        help="ray: restarts of a task whose process died, each from the last checkpoint (default 3)")


def check_arguments(parser: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """parser.error for launcher options out of range (the argument named, with its allowed values)."""
    if a.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {a.jobs}")
    if a.cpus_per_run <= 0:
        parser.error(f"--cpus-per-run must be > 0, got {a.cpus_per_run}")
    if a.gpus_per_run < 0:
        parser.error(f"--gpus-per-run must be >= 0, got {a.gpus_per_run}")
    if a.max_retries < 0:
        parser.error(f"--max-retries must be >= 0, got {a.max_retries}")
    if a.launcher == "local" and (a.ray_address or a.gpus_per_run):
        parser.error("--ray-address and --gpus-per-run need --launcher ray")


def launch_from(a: argparse.Namespace, jobs: Sequence[Job], poll_s: float = 5.0) -> dict[str, int]:
    """``launch`` with the options of ``add_arguments``."""
    return launch(jobs, a.launcher, a.jobs, a.cpus_per_run, a.gpus_per_run, a.ray_address, a.max_retries, poll_s)


def launch(
    jobs: Sequence[Job],
    launcher: str = "local",
    max_parallel: int = 2,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
    ray_address: str | None = None,
    max_retries: int = 3,
    poll_s: float = 5.0,
) -> dict[str, int]:
    """Run every job; returns {job name: exit status} (0 also for a job with nothing to do; with
    Ray, the last attempt's status, or -1 when Ray gave up on the task)."""
    if launcher not in LAUNCHERS:
        raise ValueError(f"launcher: must be one of {LAUNCHERS}, got {launcher!r}")
    if launcher == "local":
        return launch_local(jobs, max_parallel, poll_s)
    return launch_ray(jobs, max_parallel, cpus_per_run, gpus_per_run, ray_address, max_retries)


def _start(job: Job, cmd: list[str]) -> tuple[subprocess.Popen, tempfile.TemporaryDirectory | None]:
    scratch = tempfile.TemporaryDirectory(prefix="job_") if job.cwd is None else None
    cwd = scratch.name if scratch is not None else job.cwd
    job.log.parent.mkdir(parents=True, exist_ok=True)
    with job.log.open("a") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(cmd, cwd=cwd, stdout=out, stderr=subprocess.STDOUT), scratch


def launch_local(jobs: Sequence[Job], max_parallel: int = 2, poll_s: float = 5.0) -> dict[str, int]:
    """At most ``max_parallel`` jobs at once, each started once, its command built when it starts."""
    queue, running, status = list(jobs), [], {}
    while queue or running:
        while queue and len(running) < max_parallel:
            job = queue.pop(0)
            cmd = job.command()
            if cmd is None:
                print(job.skip_note(), flush=True)
                status[job.name] = 0
                continue
            print("$", " ".join(cmd), flush=True)
            running.append((job, cmd, *_start(job, cmd)))
        if running:
            time.sleep(poll_s)
        for entry in [r for r in running if r[2].poll() is not None]:
            running.remove(entry)
            job, cmd, proc, scratch = entry
            if scratch is not None:
                scratch.cleanup()
            status[job.name] = proc.returncode
            print(f"exit {proc.returncode}: {' '.join(cmd[1:])}", flush=True)
    return status


class JobFailed(RuntimeError):
    """A job's process ended with a non-zero status (Ray retries the task on it)."""


def run_job(job: Job) -> int:
    """One attempt at a job, inside a Ray task: the command is built here, at the attempt, so that
    a retry continues from what the killed attempt left (a learning run's checkpoint)."""
    cmd = job.command()
    if cmd is None:
        print(job.skip_note(), flush=True)
        return 0
    print("$", " ".join(cmd), flush=True)
    proc, scratch = _start(job, cmd)
    code = proc.wait()
    if scratch is not None:
        scratch.cleanup()
    if code != 0:
        raise JobFailed(f"{job.name}: exit {code}: {' '.join(cmd[1:])}")
    return code


def init_ray(max_parallel: int = 2, cpus_per_run: float = 1.0, ray_address: str | None = None) -> None:
    """Join the cluster at ``ray_address``, or start a local Ray of ``max_parallel * cpus_per_run`` CPUs
    (as many runs at once as the local pool would run)."""
    ray = import_ray()
    # the job processes' output goes to their logs; the tasks print their commands
    if ray_address is not None:
        ray.init(address=ray_address, log_to_driver=True)
    else:
        ray.init(num_cpus=max_parallel * cpus_per_run, include_dashboard=False, log_to_driver=True)


@contextlib.contextmanager
def session(a: argparse.Namespace) -> Iterator[None]:
    """With ``--launcher ray``: one Ray for every ``launch_from`` inside (training, then the
    evaluations), shut down at the end; with ``local``: nothing."""
    if a.launcher != "ray":
        yield
        return
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        init_ray(a.jobs, a.cpus_per_run, a.ray_address)
    try:
        yield
    finally:
        if started:
            ray.shutdown()


def import_ray():
    """The ``ray`` module, or SystemExit with the install command."""
    try:
        import ray
    except ImportError as err:
        raise SystemExit(f"--launcher ray: Ray is not installed ({err}); install it with {RAY_INSTALL}") from err
    return ray


def launch_ray(
    jobs: Sequence[Job],
    max_parallel: int = 2,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
    ray_address: str | None = None,
    max_retries: int = 3,
) -> dict[str, int]:
    """Every job a Ray task with its resources, retried on failure (``run_job``); a local Ray of
    ``max_parallel * cpus_per_run`` CPUs unless ``ray_address`` names a cluster to join."""
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        init_ray(max_parallel, cpus_per_run, ray_address)
    task = ray.remote(run_job).options(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=max_retries,
                                       retry_exceptions=True)  # fmt: skip
    try:
        pending = {task.remote(job): job for job in jobs}
        status = {}
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ref)
            try:
                status[job.name] = ray.get(ref)
                print(f"done: {job.name}", flush=True)
            except Exception as err:  # the last attempt's failure, after max_retries retries
                cause = getattr(err, "cause", err)
                print(f"failed after {max_retries} retries: {cause}", flush=True)
                status[job.name] = -1
        return status
    finally:
        if started:
            ray.shutdown()


def live_processes(script: Path, flags: dict[str, str], cwd: Path) -> list[int]:
    """Pids of the live processes running ``script`` with these ``--flag value`` pairs in
    ``cwd`` (Linux ``/proc``; elsewhere none are seen): a run that another launcher is still
    executing, which must not be started twice (two processes would write one run folder)."""
    found = []
    proc = Path("/proc")
    if not proc.is_dir():
        return found
    for entry in proc.iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
            where = Path(os.readlink(entry / "cwd"))
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if str(script) not in argv or where.resolve() != cwd.resolve():
            continue
        pairs = {argv[i]: argv[i + 1] for i in range(len(argv) - 1) if argv[i].startswith("--")}
        if all(pairs.get(k) == v for k, v in flags.items()):
            found.append(int(entry.name))
    return sorted(found)
