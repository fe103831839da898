"""One figure style for every figure PSS draws (run folders, ``pss report``, ``pss robot
report``), and the two figures a run folder holds: the response spectrum and the learning curve.

matplotlib runs on its Agg backend (no display); colours are the Okabe-Ito palette, which stays
readable for colour-blind readers and in grey-scale print.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#999999"]
"""Okabe-Ito colours, in the order figures use them."""
MODE_COLORS = {"pss": "#0072B2", "full": "#D55E00"}
"""PSS and full latent keep their colours in every figure."""
STYLE = {
    "font.size": 8,
    "axes.titlesize": 9,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "legend.framealpha": 0.85,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "figure.dpi": 120,
    "savefig.dpi": 120,
}


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend with the PSS style applied."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(STYLE)
    return plt


def save(fig: Any, path: str | Path) -> None:
    """Lay out, write and close ``fig``."""
    plt = pyplot()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_spectrum(
    energy: np.ndarray, path: str | Path, k: int | None = None, title: str = ""
) -> None:
    """Cumulative response energy E(k) against k ``[D]``, with the isotropic k/D diagonal."""
    plt = pyplot()
    d = len(energy)
    ks = np.arange(1, d + 1)
    fig, ax = plt.subplots(figsize=(4.5, 3.4))
    ax.plot(ks, energy, "o-", ms=3, color=PALETTE[0], label="E(k)")
    ax.plot(ks, ks / d, ":", color="gray", label="isotropic k/D")
    if k is not None:
        ax.axvline(k, color=PALETTE[1], lw=1, label=f"k={k}: E={energy[k - 1]:.3f}")
    ax.set_xlabel("k (controlled directions)")
    ax.set_ylabel("cumulative response energy")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(0.5, d + 0.5)
    ax.legend(loc="lower right")
    ax.set_title(title or f"response spectrum (D={d})")
    save(fig, path)


def read_evals(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of an ``evals.csv`` as float arrays (empty dict for an empty file)."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in (rows[0].keys() if rows else [])}


def plot_curves(
    curves: dict[str, str | Path], path: str | Path, baseline: float | None = None, title: str = ""
) -> None:
    """Success rate vs env steps for several runs (label -> evals.csv), with Wilson bands."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    for i, (label, p) in enumerate(curves.items()):
        e = read_evals(p)
        if not e:
            continue
        c = PALETTE[i % len(PALETTE)]
        ax.plot(e["env_steps"], e["success_rate"], "o-", ms=3, color=c, label=label)
        ax.fill_between(e["env_steps"], e["ci_low"], e["ci_high"], color=c, alpha=0.12)
    if baseline is not None:
        ax.axhline(baseline, color="gray", ls="--", lw=1, label=f"frozen base {baseline:.2f}")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate (95% Wilson band)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend()
    ax.set_title(title)
    save(fig, path)
