"""Small-sample statistics for exact-paired evaluation (no scipy).

The paper's held-out evidence is 12 exact-paired units per task (6 scene seeds
x 2 noise banks), so every number here is exact or explicitly resampled with a
seed given by the caller:

* :func:`binomial_cdf` / :func:`binomial_two_sided_p` -- exact binomial tails,
  computed with rational arithmetic.
* :func:`mcnemar_exact` -- McNemar's exact (conditional binomial) test on the
  discordant pairs of two paired binary outcomes.
* :func:`clopper_pearson` -- exact 95% interval of one success rate.
* :func:`paired_bootstrap_ci` -- percentile bootstrap of a paired difference in
  success rate, resampling whole clusters (scene seeds) so that the two
  noise-bank runs of one scene are not counted as independent scenes.
* :func:`seed_mean_difference` -- the mean over training seeds of a paired
  difference, with a scene-bootstrap CI and a sign-flip test over scenes.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from fractions import Fraction

import numpy as np

__all__ = [
    "binomial_cdf",
    "binomial_two_sided_p",
    "clopper_pearson",
    "discordant_counts",
    "mcnemar_exact",
    "paired_bootstrap_ci",
    "seed_mean_difference",
]


def _as_bool_list(x: Sequence, name: str) -> list[bool]:
    out = []
    for i, v in enumerate(x):
        if isinstance(v, (bool, np.bool_)) or v in (0, 1):
            out.append(bool(v))
        else:
            raise ValueError(f"{name}[{i}] must be a binary outcome (bool or 0/1), got {v!r}")
    return out


def binomial_cdf(k: int, n: int, p: float | Fraction = Fraction(1, 2)) -> float:
    """``P(X <= k)`` for ``X ~ Binomial(n, p)``, exact for rational ``p``.

    Args:
        k: the upper end of the tail (values outside ``[0, n]`` are clipped).
        n: the number of trials, ``>= 0``.
        p: the success probability (a ``Fraction`` keeps the sum exact).

    Examples:
        >>> binomial_cdf(0, 3)  # (1/2) ** 3
        0.125
        >>> binomial_cdf(3, 3)
        1.0
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if not 0 <= p <= 1:  # also refuses NaN
        raise ValueError(f"p must be in [0, 1], got {p!r}")
    if k < 0:
        return 0.0
    k = min(k, n)
    p = Fraction(p) if not isinstance(p, float) else p
    if isinstance(p, Fraction):
        q = 1 - p
        return float(sum(math.comb(n, i) * p**i * q ** (n - i) for i in range(k + 1)))
    # Floats (used by the interval search): sum in log space for stability.
    if p <= 0.0:
        return 1.0
    if p >= 1.0:
        return 1.0 if k >= n else 0.0
    lp, lq = math.log(p), math.log1p(-p)
    terms = [
        math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) + i * lp + (n - i) * lq
        for i in range(k + 1)
    ]
    m = max(terms)
    return min(1.0, math.exp(m) * sum(math.exp(t - m) for t in terms))


def binomial_two_sided_p(k: int, n: int) -> float:
    """Exact two-sided p-value of ``k`` successes in ``n`` fair coin flips.

    Doubles the smaller tail and caps at 1 (the symmetric case of the exact
    binomial test, which is what McNemar's exact test reduces to).

    Examples:
        >>> binomial_two_sided_p(0, 7)  # 2 * (1/2) ** 7
        0.015625
        >>> binomial_two_sided_p(0, 0)
        1.0
    """
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 1.0
    tail = Fraction(
        sum(math.comb(n, i) for i in range(min(k, n - k) + 1)),
        2**n,
    )
    return float(min(Fraction(1), 2 * tail))


def discordant_counts(reference: Sequence, other: Sequence) -> tuple[int, int]:
    """Discordant pair counts ``(b, c)`` of two paired binary outcomes.

    ``b`` counts units where only ``other`` succeeds, ``c`` units where only
    ``reference`` succeeds.

    Examples:
        >>> discordant_counts([0, 0, 1, 1], [1, 0, 0, 1])
        (1, 1)
    """
    ref = _as_bool_list(reference, "reference")
    oth = _as_bool_list(other, "other")
    if len(ref) != len(oth):
        raise ValueError(f"paired outcomes differ in length: {len(ref)} vs {len(oth)}")
    b = sum((not r) and o for r, o in zip(ref, oth))
    c = sum(r and (not o) for r, o in zip(ref, oth))
    return b, c


def mcnemar_exact(reference: Sequence, other: Sequence) -> float:
    """Exact two-sided McNemar p-value for paired binary outcomes.

    Conditional on the ``n = b + c`` discordant pairs, ``b ~ Binomial(n, 1/2)``
    under the null of equal success rates; the p-value is
    ``min(1, 2 * P(X <= min(b, c)))``. Concordant pairs carry no information
    and no discordant pair gives ``p = 1``.

    Args:
        reference: per-unit outcomes of the reference policy (bool or 0/1).
        other: the paired outcomes of the compared policy, same order.

    Examples:
        >>> mcnemar_exact([0] * 12, [1] * 7 + [0] * 5)  # 7 discordant, all one way
        0.015625
        >>> mcnemar_exact([1, 0, 1], [1, 0, 1])
        1.0
    """
    b, c = discordant_counts(reference, other)
    return binomial_two_sided_p(min(b, c), b + c)


def clopper_pearson(
    successes: int, n: int, *, confidence: float = 0.95, tol: float = 1e-10
) -> tuple[float, float]:
    """Exact (Clopper-Pearson) confidence interval of a binomial success rate.

    Found by bisection on the exact binomial tails, so it needs no beta
    quantile function.

    Args:
        successes: number of successes ``k``.
        n: number of trials, ``>= 1``.
        confidence: two-sided coverage, in ``(0, 1)``.
        tol: bisection tolerance on the rate.

    Examples:
        >>> lo, hi = clopper_pearson(0, 12)
        >>> lo, round(hi, 4)
        (0.0, 0.2646)
        >>> lo, hi = clopper_pearson(6, 12)
        >>> round(lo, 4), round(hi, 4)
        (0.2109, 0.7891)
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"need n >= 1 and 0 <= successes <= n, got {successes}/{n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    alpha = 1.0 - confidence

    def bisect(f, lo=0.0, hi=1.0):
        # f is increasing in p; find p with f(p) = 0.
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            if f(mid) < 0:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    k = successes
    # Lower: P(X >= k | p) = alpha / 2, i.e. 1 - cdf(k - 1) increases with p.
    lower = 0.0 if k == 0 else bisect(lambda p: (1.0 - binomial_cdf(k - 1, n, p)) - alpha / 2)
    # Upper: P(X <= k | p) = alpha / 2, cdf(k) decreases with p.
    upper = 1.0 if k == n else bisect(lambda p: alpha / 2 - binomial_cdf(k, n, p))
    return lower, upper


def paired_bootstrap_ci(
    reference: Sequence,
    other: Sequence,
    *,
    clusters: Sequence | None = None,
    num_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int,
) -> tuple[float, float]:
    """Percentile bootstrap CI of the paired success difference ``other - reference``.

    Each resample draws whole clusters with replacement (by default every unit
    is its own cluster). Passing the scene seed as the cluster keeps the two
    noise-bank runs of one scene together, which is the honest choice when
    banks share a scene (the paper's "12 units are not 12 independent scene
    samples").

    Args:
        reference: per-unit binary outcomes of the reference policy.
        other: paired outcomes of the compared policy.
        clusters: optional per-unit cluster labels (e.g. scene seeds).
        num_resamples: number of bootstrap resamples.
        confidence: two-sided coverage.
        seed: seed of the resampling generator (explicit: no hidden randomness).

    Returns:
        ``(low, high)`` in rate units (multiply by 100 for percentage points).

    Examples:
        >>> paired_bootstrap_ci([0, 1, 0], [0, 1, 0], seed=0)
        (0.0, 0.0)
        >>> lo, hi = paired_bootstrap_ci([0] * 6, [1] * 6, seed=0)
        >>> lo, hi
        (1.0, 1.0)
    """
    ref = np.asarray(_as_bool_list(reference, "reference"), dtype=np.float64)
    oth = np.asarray(_as_bool_list(other, "other"), dtype=np.float64)
    if ref.shape != oth.shape:
        raise ValueError(f"paired outcomes differ in length: {ref.size} vs {oth.size}")
    if ref.size == 0:
        raise ValueError("paired_bootstrap_ci needs at least one unit")
    if num_resamples < 1:
        raise ValueError(f"num_resamples must be >= 1, got {num_resamples}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    diff = oth - ref
    if clusters is None:
        labels = np.arange(diff.size)
    else:
        if len(clusters) != diff.size:
            raise ValueError(f"clusters has {len(clusters)} labels for {diff.size} units")
        _, labels = np.unique(np.asarray([str(c) for c in clusters]), return_inverse=True)
    n_clusters = int(labels.max()) + 1
    sums = np.bincount(labels, weights=diff, minlength=n_clusters)
    sizes = np.bincount(labels, minlength=n_clusters).astype(np.float64)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n_clusters, size=(num_resamples, n_clusters))
    stats = sums[idx].sum(1) / sizes[idx].sum(1)
    alpha = 1.0 - confidence
    lo, hi = np.quantile(stats, [alpha / 2, 1.0 - alpha / 2])
    return float(lo), float(hi)


def seed_mean_difference(
    reference: Sequence,
    others: Sequence[Sequence],
    *,
    clusters: Sequence,
    num_resamples: int = 10_000,
    seed: int = 0,
) -> dict[str, float]:
    """The mean over training seeds of the paired difference ``others - reference``.

    Per unit, the difference is the mean outcome over ``others`` (one run per training
    seed) minus the reference's. Its mean gets a percentile bootstrap CI that resamples
    whole clusters (scene seeds) and a two-sided sign-flip randomisation p over the
    clusters' sums. Both draw from one ``random.Random(seed)``, bootstrap first, so a
    given seed repeats every number (the rounds-10-to-20 tables used seed 0).

    Args:
        reference: per-unit binary outcomes of the reference (e.g. the released student),
            or one such sequence per training seed of a reference method (averaged per
            unit, e.g. PPO's seeds beside OPD's).
        others: one sequence of per-unit outcomes per training seed, paired with it.

    Keyword Args:
        clusters: per-unit cluster labels (the scene seed).
        num_resamples: resamples of the bootstrap and of the sign-flip test each.
        seed: seed of the generator.

    Returns:
        ``difference`` (rate units), ``ci_low`` / ``ci_high`` (95 %), ``sign_flip_p``,
        ``mean_other`` (the seeds' mean success rate) and ``units``.

    Examples:
        >>> r = seed_mean_difference([0, 0, 1, 1], [[1, 1, 1, 1], [1, 0, 1, 1]],
        ...                          clusters=[7, 7, 8, 8], num_resamples=200)
        >>> r["difference"], r["mean_other"]
        (0.375, 0.875)
        >>> 0 < r["sign_flip_p"] <= 1 and r["ci_low"] <= r["difference"] <= r["ci_high"]
        True
        >>> seed_mean_difference([[0, 0, 1, 1], [0, 1, 1, 1]], [[1, 1, 1, 1]],
        ...                      clusters=[7, 7, 8, 8], num_resamples=200)["difference"]
        0.375
    """
    if len(reference) and hasattr(reference[0], "__len__"):  # one run per reference seed
        ref_runs = [_as_bool_list(r, f"reference[{i}]") for i, r in enumerate(reference)]
        if len({len(r) for r in ref_runs}) != 1:
            raise ValueError(f"reference runs differ in length: {[len(r) for r in ref_runs]}")
        ref = [sum(col) / len(ref_runs) for col in zip(*ref_runs, strict=True)]
    else:
        ref = [float(x) for x in _as_bool_list(reference, "reference")]
    runs = [_as_bool_list(o, f"others[{i}]") for i, o in enumerate(others)]
    if not runs:
        raise ValueError("seed_mean_difference needs at least one run in others")
    bad = [i for i, o in enumerate(runs) if len(o) != len(ref)]
    if bad or len(clusters) != len(ref) or not ref:
        raise ValueError(
            f"paired outcomes must have one entry per unit ({len(ref)}): others {bad} and "
            f"clusters ({len(clusters)}) must match, with at least one unit"
        )
    if num_resamples < 1:
        raise ValueError(f"num_resamples must be >= 1, got {num_resamples}")
    diffs = [sum(o[i] for o in runs) / len(runs) - ref[i] for i in range(len(ref))]
    labels = sorted(set(clusters))
    by_cluster = {c: [d for d, c2 in zip(diffs, clusters, strict=True) if c2 == c] for c in labels}
    rng = random.Random(seed)
    boots = []
    for _ in range(num_resamples):
        vals = [d for c in (rng.choice(labels) for _ in labels) for d in by_cluster[c]]
        boots.append(sum(vals) / len(vals))
    boots.sort()
    obs = abs(sum(diffs))
    sums = [sum(by_cluster[c]) for c in labels]
    hits = sum(
        abs(sum(x if rng.random() < 0.5 else -x for x in sums)) >= obs - 1e-12
        for _ in range(num_resamples)
    )
    mean = sum(diffs) / len(diffs)
    return {
        "difference": mean,
        "ci_low": boots[max(0, round(0.025 * num_resamples) - 1)],
        "ci_high": boots[max(0, round(0.975 * num_resamples) - 1)],
        "sign_flip_p": (hits + 1) / (num_resamples + 1),
        "mean_other": sum(ref) / len(ref) + mean,
        "units": len(ref),
    }
