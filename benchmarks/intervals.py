"""The statistics of an evaluation table whose rows all see the same episodes.

- ``paired_comparison``: two policies on the same episodes, the difference in success with
  Newcombe's score interval for paired proportions and the exact McNemar test (a binomial test on
  the discordant episodes, scipy);
- ``holm``: Holm's step-down adjustment of a family of p-values;
- ``object_bootstrap``: a success rate's interval from a bootstrap over objects (and over seeds
  within each object where a row has several), the uncertainty of a rate measured on a handful of
  objects, which a binomial interval over the episodes does not see.

The per-cell binomial interval is ``benchmarks.common.wilson_interval`` (scipy's Wilson interval).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def paired_comparison(first: Sequence[float], second: Sequence[float], confidence: float = 0.95) -> dict:
    """Two policies' success (0/1) on the same episodes, in the same order. Returns {"n", "both",
    "first_only", "second_only", "neither", "diff" (first's success rate minus second's), "lo", "hi"
    (Newcombe's hybrid score interval for a paired difference, method 10 of Newcombe 1998, from the
    Wilson intervals of the two rates and the phi correlation of the pairs), "p" (exact McNemar:
    two-sided binomial test of first_only against second_only, 1 without discordant episodes)}."""
    from scipy.stats import binomtest

    from benchmarks.common import wilson_interval

    a, b = np.asarray(first, dtype=float), np.asarray(second, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or not len(a):
        raise ValueError(f"first, second: need two equally long, non-empty lists of 0/1, got {a.shape} and {b.shape}")
    if not np.isin(a, (0.0, 1.0)).all() or not np.isin(b, (0.0, 1.0)).all():
        raise ValueError("first, second: successes must be 0 or 1")
    n = len(a)
    both, first_only = int(np.sum((a == 1) & (b == 1))), int(np.sum((a == 1) & (b == 0)))
    second_only, neither = int(np.sum((a == 0) & (b == 1))), int(np.sum((a == 0) & (b == 0)))
    p1, p2 = (both + first_only) / n, (both + second_only) / n
    l1, u1 = wilson_interval(both + first_only, n, confidence)
    l2, u2 = wilson_interval(both + second_only, n, confidence)
    margins = (both + first_only) * (second_only + neither) * (both + second_only) * (first_only + neither)
    phi = (both * neither - first_only * second_only) / math.sqrt(margins) if margins else 0.0
    d = p1 - p2
    lower = math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    upper = math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    discordant = first_only + second_only
    p = binomtest(first_only, discordant, 0.5).pvalue if discordant else 1.0
    return {"n": n, "both": both, "first_only": first_only, "second_only": second_only, "neither": neither,
            "diff": d, "lo": max(-1.0, d - lower), "hi": min(1.0, d + upper), "p": float(p)}  # fmt: skip


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the given order: the i-th smallest p times (m - i + 1),
    made monotone, at most 1. Rejecting where the adjusted p is under alpha keeps the chance of any
    false rejection in the family under alpha, whatever the dependence between the tests."""
    p = np.asarray(pvalues, dtype=float)
    if p.ndim != 1 or ((p < 0) | (p > 1)).any():
        raise ValueError(f"pvalues: need a list of probabilities, got {list(pvalues)}")
    order = np.argsort(p, kind="stable")
    adjusted = np.empty_like(p)
    running = 0.0
    for i, j in enumerate(order):
        running = max(running, min(1.0, (len(p) - i) * p[j]))
        adjusted[j] = running
    return [float(x) for x in adjusted]


def object_bootstrap(successes: Sequence[Sequence[float]], objects: Sequence[str], rng: np.random.Generator,
                     replicates: int = 10_000, confidence: float = 0.95) -> tuple[float, float]:
    """Percentile interval of a success rate, bootstrapping the objects and, within each, the seeds.

    successes: (seeds, episodes) 0/1, every seed on the same episodes; objects: (episodes,) the object
    of each episode. Each replicate draws the split's objects with replacement and, for each object
    drawn, the seeds with replacement (rliable's stratified bootstrap with the objects as its tasks,
    resampled too: ``StratifiedBootstrap(task_bootstrap=True)``), and takes the successes over the
    episodes drawn; rng: the seeded generator of the draws."""
    s = np.asarray(successes, dtype=float)
    if s.ndim != 2 or s.shape[1] != len(objects) or not s.size:
        raise ValueError(f"successes: need (seeds, episodes) with episodes = len(objects) = {len(objects)}, "
                         f"got shape {s.shape}")  # fmt: skip
    if replicates < 1 or not 0 < confidence < 1:
        raise ValueError(f"replicates >= 1 and 0 < confidence < 1, got {replicates} and {confidence}")
    names = sorted(set(objects))
    column = np.array([names.index(o) for o in objects])
    wins = np.stack([s[:, column == k].sum(1) for k in range(len(names))], 1)  # (seeds, objects)
    counts = np.array([np.sum(column == k) for k in range(len(names))], dtype=float)  # (objects,)
    seeds, n_objects = wins.shape
    drawn = rng.integers(n_objects, size=(replicates, n_objects))
    runs = rng.integers(seeds, size=(replicates, n_objects, seeds))
    rate = wins[runs, drawn[..., None]].sum((1, 2)) / (seeds * counts[drawn].sum(1))
    tail = (1 - confidence) / 2
    lo, hi = np.quantile(rate, [tail, 1 - tail])
    return float(lo), float(hi)
