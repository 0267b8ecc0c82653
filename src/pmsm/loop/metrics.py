"""Aggregates over Monte Carlo runs: means with standard errors, quantiles, rates with Wilson intervals.

The loss of a run is ``L = J_omega + q J_u`` with ``J_omega = sum_{t=1..N} (omega_t - omega_bar)^2`` and
``J_u = sum_{t=0..N-1} |u_t|^2`` (docs/model.md, 'The loss'). Wrong direction and lost lock are rates with
Wilson intervals (docs/metrics.md). The statistics a cell's record holds are listed once, in
:mod:`pmsm.loop.columns`, which computes them with these functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Rate",
    "mcnemar_exact",
    "mean_sem",
    "paired_comparison",
    "paired_difference",
    "wilson_interval",
]


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial rate ``k / n`` (Wilson 1927); ``(nan, nan)`` for ``n = 0``.

    Unlike the normal-approximation interval it stays inside [0, 1] and does not shrink to a point at
    ``k = 0``, which is the common case for wrong direction and lost lock.

    Parameters
    ----------
    k : int
        Runs with the outcome.
    n : int
        Runs in all.
    confidence : float
        Coverage of the interval [-], in (0, 1).

    Returns
    -------
    tuple of float
        ``(low, high)`` [-], exactly 0 at ``k = 0`` and 1 at ``k = n``.
    """
    if n <= 0:
        return (math.nan, math.nan)
    from scipy import stats  # imported where needed: it costs half a second of every command's start

    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact at the edges, where rounding would exclude k/n
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


@dataclass(frozen=True)
class Rate:
    """A rate over Monte Carlo runs (wrong direction, lost lock) with its Wilson interval.

    Attributes
    ----------
    count : int
        Runs with the outcome.
    n : int
        Runs counted.
    """

    count: int
    n: int

    @property
    def rate(self) -> float:
        """``count / n`` [-]; NaN for no runs."""
        return self.count / self.n if self.n else math.nan

    @property
    def ci95(self) -> tuple[float, float]:
        """The 95 % Wilson interval ``(low, high)`` [-] (:func:`wilson_interval`)."""
        return wilson_interval(self.count, self.n)


def mean_sem(v: np.ndarray) -> tuple[float, float]:
    """Mean and standard error of the mean (NaN-free input); ``sem`` is NaN for fewer than 2 values.

    Parameters
    ----------
    v : ndarray
        The values, shape (n,), in any unit.

    Returns
    -------
    mean : float
        Their mean, in ``v``'s unit; NaN for no values.
    sem : float
        The standard error of the mean (sample std with ``ddof = 1`` over ``sqrt(n)``), in ``v``'s unit.
    """
    v = np.asarray(v, dtype=float)
    if v.size == 0:
        return (math.nan, math.nan)
    sem = float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan
    return (float(np.mean(v)), sem)


def paired_difference(a: np.ndarray, b: np.ndarray, confidence: float = 0.95) -> dict[str, float]:
    """Mean of ``a - b`` over paired runs (common random numbers), its standard error and t interval.

    Pairing removes the runs' shared noise from the difference, so that a small difference between two cells
    is resolved with far fewer runs than two independent means would need. Non-finite differences are dropped.

    Parameters
    ----------
    a, b : ndarray
        The per-run values of the two cells on the same runs, shape (n,), in one unit (the loss
        [(rad/s)^2] in the studies).
    confidence : float
        Coverage of the t interval [-], in (0, 1).

    Returns
    -------
    dict of str to float
        ``mean``, ``sem``, ``ci_low``, ``ci_high`` (in ``a``'s unit; the interval NaN for fewer than 2 pairs)
        and ``n``, the pairs used.
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d = d[np.isfinite(d)]
    mean, sem = mean_sem(d)
    if d.size < 2:
        return {"mean": mean, "sem": sem, "ci_low": math.nan, "ci_high": math.nan, "n": int(d.size)}
    from scipy import stats

    t = float(stats.t.ppf(0.5 + confidence / 2.0, d.size - 1))
    return {"mean": mean, "sem": sem, "ci_low": mean - t * sem, "ci_high": mean + t * sem, "n": int(d.size)}


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Exact McNemar test of two paired binary outcomes (e.g. wrong direction under two controllers).

    Only the discordant pairs inform the difference: ``n_ab`` runs where only ``a`` is true, ``n_ba`` where
    only ``b`` is; under the null both are equally likely, so ``n_ab ~ Binomial(n_ab + n_ba, 1/2)``. The exact
    binomial test holds for the few discordant runs a rare outcome gives, where the chi-square form does not.

    Parameters
    ----------
    a, b : ndarray
        The outcomes of the two cells on the same runs, shape (n,), read as booleans.

    Returns
    -------
    dict of str to float
        ``only_a`` (``n_ab``), ``only_b`` (``n_ba``) and the two-sided ``p_value`` [-] (1 where no pair is
        discordant).
    """
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    n_ab = int(np.sum(a & ~b))
    n_ba = int(np.sum(~a & b))
    n = n_ab + n_ba
    from scipy import stats

    p = 1.0 if n == 0 else float(stats.binomtest(n_ab, n, 0.5).pvalue)
    return {"only_a": n_ab, "only_b": n_ba, "p_value": p}


def paired_comparison(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Two cells' per-run rows on the same runs (common random numbers): exact McNemar test on the
    wrong-direction outcomes and a paired t interval on the loss, over the runs neither diverged.

    Parameters
    ----------
    a, b : dict of str to ndarray
        The two cells' per-run rows, each with the columns ``run``, ``diverged``, ``wrong_direction`` and
        ``loss`` [(rad/s)^2], shape (n,); the ``run`` columns must be equal.

    Returns
    -------
    dict of str to float
        ``runs`` (the pairs neither diverged), ``wd_only_a``, ``wd_only_b``, ``wd_p_value``
        (:func:`mcnemar_exact`) and ``dloss_mean``, ``dloss_sem``, ``dloss_ci_low``, ``dloss_ci_high``,
        ``dloss_n`` (:func:`paired_difference` of ``a - b``).

    Raises
    ------
    ValueError
        Where the two cells do not hold the same runs.
    """
    if not np.array_equal(a["run"], b["run"]):
        raise ValueError("paired comparison needs the same runs in both cells")
    ok = (a["diverged"] == 0) & (b["diverged"] == 0)
    mc = mcnemar_exact(a["wrong_direction"][ok] == 1, b["wrong_direction"][ok] == 1)
    dl = paired_difference(a["loss"][ok], b["loss"][ok])
    return {"runs": int(ok.sum()), **{f"wd_{k}": v for k, v in mc.items()}, **{f"dloss_{k}": v for k, v in dl.items()}}
