"""The ledgers' updates: read, merged and written under a lock (``update_ledger``), so that commands
that run at once keep each other's rows; Table 1's merge (``merge_into``). ``benchmarks/learning.py``
updates its ledgers the same way."""

from __future__ import annotations

import contextlib
from pathlib import Path

from benchmarks.common import HYBRID_AGENTS, read_ledger, run_key, write_ledger
from benchmarks.pipeline.references import episode_table
from benchmarks.pipeline.summary import summarise


@contextlib.contextmanager
def ledger_lock(work: Path):
    """Holds an exclusive lock (``<work>/ledger.lock``) while one command reads, merges and writes the
    ledger, so that commands that run at once (one per agent, say) never write over each other."""
    import fcntl

    work.mkdir(parents=True, exist_ok=True)
    with open(work / "ledger.lock", "w") as f:  # closing the file releases the lock
        fcntl.flock(f, fcntl.LOCK_EX)
        yield


def update_ledger(path: Path, env_id: str, lock_dir: Path, change) -> dict:
    """The ledger at ``path`` as ``change`` (ledger -> ledger) makes it from the ledger as it is now,
    read, changed and written under the lock of ``lock_dir`` (``ledger_lock``)."""
    with ledger_lock(lock_dir):
        book = change(read_ledger(path, env_id))
        write_ledger(path, book)
    return book


def merge_into(current: dict, header: dict, rows: dict, refs: dict, protocol: dict, found: dict) -> dict:
    """The ledger to write: ``header`` (budget, protocol, command, ...), the ledger's runs as they are
    now (``current``, read under the lock) with this command's ``rows`` ({(agent, seed, precision):
    record}) in their place, this command's references ``refs``, the protocol's episode table
    (``episode_table`` from the pusher's episodes run now, ``found``, or the ledger's), and the summary."""
    runs = {run_key(r): r for r in current.get("runs", [])}
    runs.update(rows)
    book = {**header, "episodes": episode_table(protocol, found, current.get("episodes", {})), "references": refs,
            "runs": sorted(runs.values(), key=lambda r: (HYBRID_AGENTS.index(r["agent"]), r["seed"], r["precision"]))}  # fmt: skip
    book["summary"] = summarise(book)
    return book


def ledger_file(folder: Path, budget: str) -> Path:
    return Path(folder) / f"table1_{budget}.json"
