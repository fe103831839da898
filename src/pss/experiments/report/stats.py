"""Statistics over seeds for the report (docs/protocol.md): intervals of the mean labelled with
their method and n (Student-t with few runs, rliable's stratified bootstrap with more), the
interquartile mean where it means something, paired-by-seed tests with Welch's beside them, and
verdicts computed from the intervals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pss.errors import MissingExtraError


def _rliable():
    try:
        from rliable import library as rly
        from rliable import metrics as rm
    except ImportError as e:
        raise MissingExtraError("rliable", "report", "pss report's bootstrap intervals") from e
    return rly, rm


def aggregate(groups: dict[str, list[float]], reps: int, seed: int) -> dict[str, dict[str, float]]:
    """Mean and IQM over seeds with 95 % stratified-bootstrap intervals (rliable)."""
    rly, rm = _rliable()
    scores = {k: np.asarray(v, dtype=float).reshape(-1, 1) for k, v in groups.items() if len(v)}
    if not scores:
        return {}
    np.random.seed(seed)  # rliable draws from numpy's global stream
    agg = lambda x: np.array([rm.aggregate_mean(x), rm.aggregate_iqm(x)])  # noqa: E731
    point, ci = rly.get_interval_estimates(scores, agg, reps=reps)
    return {
        k: {
            "n": len(groups[k]),
            "mean": float(point[k][0]),
            "mean_lo": float(ci[k][0, 0]),
            "mean_hi": float(ci[k][1, 0]),
            "iqm": float(point[k][1]),
            "iqm_lo": float(ci[k][0, 1]),
            "iqm_hi": float(ci[k][1, 1]),
        }
        for k in scores
    }


def probability_of_improvement(
    x: list[float], y: list[float], reps: int, seed: int
) -> tuple[float, float, float]:
    """P(X > Y) over seeds with a 95 % bootstrap interval (rliable), X and Y final-window means."""
    rly, rm = _rliable()
    np.random.seed(seed)
    pair = {"x,y": (np.asarray(x, float).reshape(-1, 1), np.asarray(y, float).reshape(-1, 1))}
    point, ci = rly.get_interval_estimates(pair, rm.probability_of_improvement, reps=reps)
    return float(point["x,y"]), float(ci["x,y"][0]), float(ci["x,y"][1])


# ------------------------------------------------------------------------------ over seeds
T_BELOW = 10
"""Below this many runs an interval over seeds is Student-t's; from it on, rliable's stratified
bootstrap (with 3 runs a percentile bootstrap returns exactly [min, max] of the seeds)."""
IQM_MIN = 8
"""The interquartile mean is shown from this many runs (below it, it equals or nearly equals the
mean and says nothing more)."""
ALPHA = 0.05


def _scipy_stats():
    try:
        from scipy import stats
    except ImportError as e:  # pragma: no cover - scipy comes with the report extra
        raise MissingExtraError(
            "scipy", "report", "pss report's t intervals and paired tests"
        ) from e
    return stats


@dataclass(frozen=True)
class Interval:
    """A mean over runs with its 95 % interval, the method that made it and n."""

    mean: float
    lo: float | None
    hi: float | None
    n: int
    method: str
    """``t``, ``stratified bootstrap`` or ``none`` (one run)."""
    low: float
    high: float
    """The range of the runs (min, max): shown as a range, never as an interval."""
    clipped: bool = False
    """The t interval ran past [0, 1] and was cut to it (said in the label)."""

    def text(self, nd: int = 3) -> str:
        if self.lo is None:
            return f"{self.mean:.{nd}f} (n={self.n})"
        return f"{self.mean:.{nd}f} [{self.lo:.{nd}f}, {self.hi:.{nd}f}] ({self.label})"

    @property
    def label(self) -> str:
        if self.lo is None:
            return f"n={self.n}"
        cut = ", clipped to [0, 1]" if self.clipped else ""
        return f"{self.method} 95% CI{cut}, n={self.n}"

    def range_text(self, nd: int = 3) -> str:
        return f"{self.low:.{nd}f}–{self.high:.{nd}f}" if self.n > 1 else f"{self.low:.{nd}f}"


def _cut(lo: float, hi: float, floor: float, ceil: float) -> tuple[float, float, bool]:
    """``(lo, hi)`` cut to ``[floor, ceil]``, and whether anything was cut."""
    return max(lo, floor), min(hi, ceil), lo < floor or hi > ceil


def mean_interval(values: list[float], reps: int = 2000, seed: int = 0) -> Interval:
    """The mean of ``values`` (one success rate per run, in [0, 1]) with a Student-t 95 % interval
    below :data:`T_BELOW` runs and rliable's stratified-bootstrap interval from it on.

    A t interval of few seeds can run past [0, 1] (two seeds: t = 12.7 times the standard
    error); it is cut to [0, 1], where every success rate lies, and its label says so, so a
    reader never sees a success rate of -0.75 or 1.49 printed as a bound."""
    x = np.asarray(values, float)
    n = len(x)
    if n == 0:
        raise ValueError("mean_interval of no runs")
    m, low, high = float(x.mean()), float(x.min()), float(x.max())
    if n == 1:
        return Interval(m, None, None, 1, "none", low, high)
    if n < T_BELOW:
        st = _scipy_stats()
        half = float(st.t.ppf(1 - ALPHA / 2, n - 1) * x.std(ddof=1) / np.sqrt(n))
        lo, hi, clipped = _cut(m - half, m + half, 0.0, 1.0)
        return Interval(m, lo, hi, n, "t", low, high, clipped)
    a = aggregate({"x": list(x)}, reps, seed)["x"]
    return Interval(m, a["mean_lo"], a["mean_hi"], n, "stratified bootstrap", low, high)


def iqm(values: list[float]) -> float | None:
    """The interquartile mean (rliable's), or None below :data:`IQM_MIN` runs."""
    if len(values) < IQM_MIN:
        return None
    _, rm = _rliable()
    return float(rm.aggregate_iqm(np.asarray(values, float).reshape(-1, 1)))


VERDICTS = ("confirmed", "not distinguishable", "contradicted", "too few seeds")


@dataclass(frozen=True)
class PairedTest:
    """A claim "a > b" tested on runs paired by seed (and, beside it, unpaired by Welch)."""

    a: str
    b: str
    n: int
    """Seeds both conditions ran."""
    diff: float
    """Mean of a - b over the paired seeds."""
    lo: float
    hi: float
    """Paired-by-seed Student-t 95 % interval of the difference."""
    p_paired: float
    p_welch: float
    verdict: str
    """confirmed (the interval lies above 0), contradicted (below 0), not distinguishable, or
    too few seeds (fewer than 2 pairs)."""
    clipped: bool = False
    """The interval ran past [-1, 1], the range of a difference of two rates, and was cut to it."""
    p_sign_flip: float | None = None
    """Exact sign-flip permutation p of the paired differences, for 2 <= n <= SIGN_FLIP_MAX_N."""

    def text(self, nd: int = 3) -> str:
        if self.verdict == "too few seeds":
            return f"{self.a} − {self.b}: n={self.n} paired seeds, too few to test"
        cut = ", clipped to [-1, 1]" if self.clipped else ""
        return (
            f"{self.a} − {self.b} = {self.diff:+.{nd}f} [{self.lo:+.{nd}f}, {self.hi:+.{nd}f}] "
            f"(paired t 95% CI{cut}, n={self.n}; paired p = {self.p_paired:.3g}, "
            f"Welch p = {self.p_welch:.3g})"
        )


def verdict(lo: float, hi: float, n: int) -> str:
    """The verdict on "a > b" from the paired interval of a - b."""
    if n < 2:
        return "too few seeds"
    if lo > 0:
        return "confirmed"
    if hi < 0:
        return "contradicted"
    return "not distinguishable"


def paired_test(a: dict[int, float], b: dict[int, float], names: tuple[str, str]) -> PairedTest:
    """Test "a > b" on the seeds both ran (``seed -> value``, each a rate in [0, 1]). The paired
    interval is cut to [-1, 1] where it runs past it (few seeds) and then says so; the verdict,
    which reads only the interval's sign, is the same either way."""
    st = _scipy_stats()
    seeds = sorted(set(a) & set(b))
    n = len(seeds)
    d = np.array([a[s] - b[s] for s in seeds], float)
    if n < 2:
        m = float(d.mean()) if n else float("nan")
        return PairedTest(*names, n, m, m, m, float("nan"), float("nan"), "too few seeds")
    m, sd = float(d.mean()), float(d.std(ddof=1))
    # every seed moved by the same amount (up to rounding: rates are fractions like 53/60, whose
    # float differences agree only to ~1e-16): the t statistic is undefined
    if sd <= 1e-9 * max(1.0, abs(m)):
        lo = hi = m
        # the exact sign-flip p stands in (2 / 2^n for a nonzero shift), not a p of 0 that
        # would confirm a claim on two seeds
        p = sign_flip_p(list(d)) if m != 0 else 1.0
    else:
        half = float(st.t.ppf(1 - ALPHA / 2, n - 1) * sd / np.sqrt(n))
        lo, hi = m - half, m + half
        p = float(st.ttest_rel([a[s] for s in seeds], [b[s] for s in seeds]).pvalue)
    xa, xb = np.array(list(a.values()), float), np.array(list(b.values()), float)
    if len(xa) > 1 and len(xb) > 1 and (xa.std() > 0 or xb.std() > 0):
        pw = float(st.ttest_ind(xa, xb, equal_var=False).pvalue)
    else:
        pw = float("nan")
    lo, hi, clipped = _cut(lo, hi, -1.0, 1.0)
    flip = sign_flip_p(list(d)) if n <= SIGN_FLIP_MAX_N else None
    return PairedTest(*names, n, m, lo, hi, p, pw, verdict(lo, hi, n), clipped, flip)


SIGN_FLIP_MAX_N = 5
"""Up to this many pairs the report gives the exact sign-flip permutation p beside the t test:
a check that leans on no normality, with a floor of ``2 / 2^n`` (0.25 at n = 3, 0.0625 at
n = 5), so below n = 6 it can never reach 0.05 and a seed more is worth more than a weaker test."""


def sign_flip_p(diffs: list[float]) -> float:
    """Exact two-sided sign-flip permutation p of "the mean of the paired differences is 0":
    the share of the ``2^n`` sign patterns whose mean is at least as far from 0 as the observed
    one (the observed pattern among them, so the floor is ``2 / 2^n`` for untied data)."""
    d = np.asarray(diffs, float)
    n = len(d)
    if n == 0:
        return float("nan")
    signs = np.array(np.meshgrid(*([[-1.0, 1.0]] * n), indexing="ij")).reshape(n, -1).T
    means = np.abs(signs @ np.abs(d)) / n
    observed = abs(float(d.mean()))
    return float(np.mean(means >= observed - 1e-12))


def holm(pvalues: list[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p-values (NaN ones are left out and stay NaN):
    the i-th smallest of m becomes ``max_{j <= i} min(1, (m - j + 1) p_(j))``."""
    p = np.asarray(pvalues, float)
    out = np.full(p.shape, np.nan)
    idx = [i for i in range(len(p)) if np.isfinite(p[i])]
    m = len(idx)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda i: p[i])):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()


def verdict_from_p(p: float, effect: float, n: int, min_n: int = 2) -> str:
    """The verdict on "a > b" from a (family-adjusted) p-value and the sign of the effect."""
    if n < min_n or not np.isfinite(p):
        return "too few seeds"
    if p < ALPHA:
        return "confirmed" if effect > 0 else "contradicted"
    return "not distinguishable"


def sign_test(wins: int, losses: int) -> float:
    """Two-sided binomial sign-test p-value of ``wins`` against ``losses`` (ties left out)."""
    n = wins + losses
    if n == 0:
        return 1.0
    return float(_scipy_stats().binomtest(wins, n, 0.5).pvalue)


def curve_band(
    curves: list[np.ndarray], reps: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Per evaluation, the mean over seeds and its 95 % band: Student-t below :data:`T_BELOW`
    seeds, a percentile bootstrap over seeds from it on; and the method's name."""
    m = np.stack(curves)  # [seeds, evals]
    n = len(m)
    mean = m.mean(0)
    if n < 2:
        return mean, mean, mean, ""
    if n < T_BELOW:
        half = _scipy_stats().t.ppf(1 - ALPHA / 2, n - 1) * m.std(0, ddof=1) / np.sqrt(n)
        return mean, mean - half, mean + half, "t"
    rng = np.random.default_rng(seed)
    boots = m[rng.integers(0, n, size=(reps, n))].mean(1)
    return mean, np.percentile(boots, 2.5, axis=0), np.percentile(boots, 97.5, axis=0), "bootstrap"
