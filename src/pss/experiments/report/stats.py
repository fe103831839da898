"""Statistics over seeds for the report (rliable's stratified bootstrap, IQM, probability of
improvement)."""

from __future__ import annotations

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


def _band(
    curves: list[np.ndarray], reps: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and a 95 % percentile-bootstrap band, per evaluation."""
    m = np.stack(curves)  # [seeds, evals]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(m), size=(reps, len(m)))
    boots = m[idx].mean(1)  # [reps, evals]
    return m.mean(0), np.percentile(boots, 2.5, axis=0), np.percentile(boots, 97.5, axis=0)
