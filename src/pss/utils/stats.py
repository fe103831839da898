"""Evaluation statistics of the paper's protocol (docs/protocol.md): Wilson intervals for
success rates and the learning-curve summaries (final-window mean, stable-80 step, late-training
variability, post-threshold regressions)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pss.errors import PSSError


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Two-sided Wilson score interval for a binomial proportion (95 % by default).

    The paper's hardware table: 2/10 -> [0.057, 0.510], 6/10 -> [0.313, 0.832].
    """
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


class TooFewEvaluations(PSSError):
    """A curve metric asked of a curve with fewer evaluations than it needs."""


def final_window_mean(
    rates: Sequence[float],
    window: int = 5,
    steps: Sequence[int] | None = None,
    horizon: int | None = None,
) -> float:
    """Mean of the last ``window`` evaluations (the paper's endpoint metric, docs/protocol.md).

    With a reporting ``horizon`` (and the evaluations' env ``steps``), only evaluations at or
    before it count: Flow-Lift's last five at or before 2e6 steps in runs of about 4e6. A curve
    with fewer than ``window`` such evaluations raises :class:`TooFewEvaluations`.
    """
    r = list(rates)
    if horizon is not None:
        if steps is None or len(steps) != len(r):
            raise PSSError("final_window_mean: a horizon needs the evaluations' env steps")
        r = [x for s, x in zip(steps, r, strict=True) if s <= horizon]
    if len(r) < window:
        where = f" at or before {horizon:,} env steps" if horizon is not None else ""
        raise TooFewEvaluations(
            f"only {len(r)} evaluation(s){where}; the final-window mean needs {window}"
        )
    return float(np.mean(r[-window:]))


def stable_step(
    steps: Sequence[int], rates: Sequence[float], threshold: float = 0.8, run: int = 3
) -> int | None:
    """Env steps of the third checkpoint of the first run of ``run`` evaluations >= threshold."""
    count = 0
    for s, r in zip(steps, rates, strict=False):
        count = count + 1 if r >= threshold else 0
        if count == run:
            return int(s)
    return None


def late_window(n: int, fraction: float = 0.2, rounding: str = "ceil") -> int:
    """How many of ``n`` evaluated checkpoints "the final ``fraction``" is: ``ceil`` (at least
    that fraction; 3 of 11 for 20 %) or ``floor`` (at most it; 2 of 11), never fewer than 1."""
    if rounding not in ("ceil", "floor"):
        raise PSSError(f"rounding must be 'ceil' or 'floor', got {rounding!r}")
    k = math.ceil(fraction * n - 1e-9) if rounding == "ceil" else math.floor(fraction * n + 1e-9)
    return max(1, int(k))


def late_variability(
    rates: Sequence[float], fraction: float = 0.2, rounding: str = "ceil"
) -> float:
    """Population std over the final ``fraction`` of evaluated checkpoints (the paper's
    late-training variability), the window rounded as :func:`late_window` says; ``nan`` when the
    window holds fewer than two evaluations (one evaluation has no spread to measure: its std
    of 0 would read as a perfectly stable policy)."""
    r = np.asarray(rates, dtype=float)
    k = late_window(r.size, fraction, rounding) if r.size else 0
    if k < 2:
        return float("nan")
    return float(np.std(r[-k:]))


def binomial_noise(p: float, episodes: int) -> float:
    """The standard deviation ``sqrt(p (1 - p) / n)`` of a success rate measured on ``n``
    episodes: the spread a late std shows from evaluation noise alone."""
    if episodes <= 0:
        return float("nan")
    p = min(max(float(p), 0.0), 1.0)
    return math.sqrt(p * (1 - p) / episodes)


def post_threshold_regressions(rates: Sequence[float], threshold: float = 0.8) -> int:
    """Evaluations below ``threshold`` after the first one at or above it."""
    r = list(rates)
    for i, x in enumerate(r):
        if x >= threshold:
            return sum(1 for y in r[i + 1 :] if y < threshold)
    return 0


def newcombe_difference(
    s1: int, n1: int, s2: int, n2: int, z: float = 1.959963984540054
) -> tuple[float, float, float]:
    """``p1 - p2`` of two independent binomial samples with Newcombe's hybrid score interval
    (his method 10, built from the two Wilson intervals; 95 % by default): ``(diff, lo, hi)``.

    Used where one seed's evaluations are compared, episode by episode (docs/robomimic.md):
    it is a statement about those episodes, not about seeds."""
    if n1 <= 0 or n2 <= 0:
        raise PSSError("newcombe_difference needs at least one episode on each side")
    p1, p2 = s1 / n1, s2 / n2
    l1, u1 = wilson_interval(s1, n1, z)
    l2, u2 = wilson_interval(s2, n2, z)
    d = p1 - p2
    lo = d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2)
    hi = d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)
    return d, max(-1.0, lo), min(1.0, hi)


def paired_t(diffs: Sequence[float], alpha: float = 0.05) -> tuple[float, float, float, float]:
    """``(mean, lo, hi, p)`` of paired differences: the Student-t ``1 - alpha`` interval of
    their mean and the two-sided one-sample t-test p of "the mean is 0" (NaN below 2 pairs;
    a zero spread gives the mean as both ends and p = NaN, not an interval of width 0 that a
    test would read as certainty)."""
    d = np.asarray(list(diffs), float)
    n = len(d)
    if n == 0:
        return (float("nan"),) * 4  # type: ignore[return-value]
    m = float(d.mean())
    if n < 2 or float(d.std(ddof=1)) == 0.0:
        return m, (float("nan") if n < 2 else m), (float("nan") if n < 2 else m), float("nan")
    try:
        from scipy import stats
    except ImportError as e:  # pragma: no cover - scipy comes with the report extra
        from pss.errors import MissingExtraError

        raise MissingExtraError("scipy", "report", "a paired t interval") from e
    sem = float(d.std(ddof=1)) / math.sqrt(n)
    half = float(stats.t.ppf(1 - alpha / 2, n - 1)) * sem
    p = float(2 * stats.t.sf(abs(m) / sem, n - 1))
    return m, m - half, m + half, p
