"""Running per-object jobs in worker processes, with a progress bar."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from tqdm import tqdm


def run_jobs(fn: Callable[..., Any], arguments: Sequence[tuple], *, jobs: int = 1, progress: bool = True,
             desc: str = "") -> list[Any]:  # fmt: skip
    """``[fn(*a) for a in arguments]``, over ``jobs`` processes; results keep input order.

    Each job is independent and seeded by its own arguments, so the results do not depend
    on ``jobs`` or on scheduling.
    """
    if jobs < 1:
        raise ValueError(f"jobs: must be >= 1, got {jobs}")
    bar = tqdm(total=len(arguments), desc=desc, disable=not progress, unit="object")
    if jobs == 1:
        results = []
        for a in arguments:
            results.append(fn(*a))
            bar.update()
        bar.close()
        return results
    # spawn: CoACD and MuJoCo hold native thread pools that must not be forked
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(fn, *a) for a in arguments]
        for f in futures:
            f.add_done_callback(lambda _: bar.update())
        results = [f.result() for f in futures]
    bar.close()
    return results
