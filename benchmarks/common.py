"""What the benchmarks and experiments share: the agents' order and names, a scratch folder, the
committed ledgers' file format and the CPU's name. A saved model is loaded by
``nonprehensile_rl.models`` (``load_agent``, ``build_actor`` and ``saved_args`` are its, named here
for the benchmarks that import them from this module).

A benchmark imports it as ``from benchmarks.common import load_agent``, an agent as ``from agents
import hysac``: the project's editable install (``pip install -e .``) puts the checkout on
``sys.path``, so ``benchmarks``, ``experiments``, ``scripts`` and ``agents`` are packages there
also for a file run as ``python benchmarks/x.py`` (the tests have them from pytest's
``pythonpath``).

- ``HYBRID_AGENTS``: the agents of the point-cloud tasks, in the order the tables list them, and
  ``AGENT_NAMES``, the names the tables give them;
- ``in_scratch_folder``: where an agent's short run writes its ``runs/`` folder;
- ``run_key``, ``read_ledger``, ``write_ledger``: the ledgers of ``docs/results/``;
- ``cpu_name``: the CPU that a figure was measured on;
- ``package_version``, ``code_digest``: what made a cached result (its physics' version, its code).
"""

from __future__ import annotations

import ast
import contextlib
import hashlib
import json
import multiprocessing
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from nonprehensile_rl.models import agent_of_model, build_actor, load_agent, saved_args  # noqa: F401  (above)

ROOT = Path(__file__).resolve().parents[1]
"""The checkout: the folder holding ``agents/``, ``benchmarks/``, ``experiments/`` and ``scripts/``."""


HYBRID_AGENTS = ("hacman", "hysac", "diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3")
"""The agents of the point-cloud tasks, in the order the benchmarks' tables list them."""
AGENT_NAMES = {"hacman": "HACMan", "hysac": "HySAC", "diff_hysac": "Diff-HySAC", "con_hysac": "Con-HySAC",
               "hybrid_diff_td3": "HybridDiff-TD3", "hybrid_con_td3": "HybridCon-TD3"}  # fmt: skip
"""The paper's name of each agent, as the tables and figures print it."""

def cpu_name() -> str:
    """The CPU's model name, with its family and model numbers where /proc/cpuinfo has them (Linux
    on x86), e.g. 'AMD EPYC (family 25, model 17)'; elsewhere what ``platform`` knows. The numbers
    tell apart kinds that share a model name, such as Zen 3 (25, 1: AVX2 only, float32) and Zen 4
    (25, 17: native bf16) EPYCs, whose CPU preset takes another precision."""
    import platform

    fields: dict[str, str] = {}  # of the first processor's block
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if not line.strip() and fields:
                break
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "cpu family", "model"):
                fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in fields and "model" in fields:
        name += f" (family {fields['cpu family']}, model {fields['model']})"
    return name


@contextlib.contextmanager
def in_scratch_folder() -> Iterator[Path]:
    """Work in a temporary folder, removed afterwards, and come back. The agents' ``train()``
    writes ``runs/{run_name}`` into the working folder (its TensorBoard writer, also under
    ``--eval-only``): a benchmark's short run in the project's ``runs/`` would become the newest
    folder of its (agent, seed), the one ``learning.py --collect`` reads."""
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as scratch:
        os.chdir(scratch)
        try:
            yield Path(scratch)
        finally:
            os.chdir(cwd)


def run_key(record: dict) -> tuple[str, int, str]:
    """A ledger record's run: (agent, seed, precision), the same seed in bf16 and in fp32 being two
    runs (learning.py's records; final_eval.py's add the number of episodes)."""
    return record["agent"], record["seed"], record["precision"]


def read_ledger(path: Path, env_id: str) -> dict:
    """A committed ledger of one task (``docs/results/<kind>_<env_id>.json``): ``{"env_id": str,
    "runs": [record, ...], ...}``; an empty one where the file does not exist yet.

    Raises ValueError when the file is another task's (its ``env_id`` is not ``env_id``)."""
    if not path.is_file():
        return {"env_id": env_id, "runs": []}
    book = json.loads(path.read_text())
    if book.get("env_id") != env_id:
        raise ValueError(f"env_id: {path} is the ledger of {book.get('env_id')!r}, not {env_id!r}")
    return book


def write_ledger(path: Path, book: dict) -> None:
    """Write a ledger as ``read_ledger`` reads it: the fields other than ``runs`` on the first line,
    then one run per line, so that the diff of a committed ledger names the runs it changed. A book
    without a ``package_version`` gets this package's, the physics its figures were measured on."""
    if "package_version" not in book:
        book = {"package_version": package_version(), **book}
    fields = "".join(f"{json.dumps(k)}: {json.dumps(v)}, " for k, v in book.items() if k != "runs")
    runs = ",\n".join(json.dumps(r) for r in book["runs"])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'{{{fields}"runs": [\n{runs}\n]}}\n')


@contextlib.contextmanager
def process_map(fn, jobs: list, processes: int) -> Iterator:
    """``fn`` over ``jobs``, results in job order: in this process (``processes`` <= 1) or in that many
    spawned worker processes, which end with the block."""
    if processes > 1:
        with multiprocessing.get_context("spawn").Pool(processes) as pool:
            yield pool.imap(fn, jobs)
    else:
        yield map(fn, jobs)


def package_version() -> str:
    """nonprehensile_gym's version, which a change of the physics bumps: a cached episode of another
    version is another simulation, never reused."""
    import nonprehensile_gym

    return nonprehensile_gym.__version__


def code_digest(*folders: str) -> str:
    """sha256 (12 hex digits) of the Python code under ``folders`` (relative to the checkout, e.g.
    "nonprehensile_gym"), each module as its syntax tree without docstrings: a change of what the code
    does changes it, an edit of a comment, a docstring or the layout does not. A cached result
    records the digest of the code that made it, and is reused only under the same."""
    h = hashlib.sha256()
    for folder in folders:
        files = sorted((ROOT / folder).rglob("*.py")) if (ROOT / folder).is_dir() else [ROOT / folder]
        if not files or not all(f.is_file() for f in files):
            raise ValueError(f"folders: {folder!r} holds no Python file under {ROOT}")
        for path in files:
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):  # docstrings, of modules, classes, functions and attributes
                for name in ("body", "orelse", "finalbody"):
                    body = getattr(node, name, None)
                    if isinstance(body, list) and body:
                        kept = [b for b in body if not (isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
                                                        and isinstance(b.value.value, str))]  # fmt: skip
                        setattr(node, name, kept or [ast.Pass()])
            h.update(path.relative_to(ROOT).as_posix().encode() + b"\0" + ast.dump(tree).encode() + b"\0")
    return h.hexdigest()[:12]


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (scipy's ``binomtest(...).proportion_ci``):
    unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or n successes."""
    from scipy.stats import binomtest

    if n <= 0:
        raise ValueError(f"n: need at least one episode, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes: must be in [0, n={n}], got {successes}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence}")
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence, method="wilson")
    return float(ci.low), float(ci.high)


def best_ms(fn, repeats: int, warmup: int = 1) -> float:
    """Fastest wall time (ms) of fn() over ``repeats`` calls after ``warmup`` untimed ones: a short
    call is either undisturbed or preempted on a shared machine, and the minimum is the undisturbed one."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)
