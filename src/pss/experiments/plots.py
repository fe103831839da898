"""Figures written into run folders: response spectrum and learning curves (matplotlib, Agg)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_spectrum(
    energy: np.ndarray, path: str | Path, k: int | None = None, title: str = ""
) -> None:
    """Cumulative response energy E(k) against k, with the isotropic k/D diagonal."""
    plt = _plt()
    d = len(energy)
    ks = np.arange(1, d + 1)
    fig, ax = plt.subplots(figsize=(4.5, 3.4), dpi=120)
    ax.plot(ks, energy, "o-", ms=3, color="#0072B2", label="E(k)")
    ax.plot(ks, ks / d, ":", color="gray", label="isotropic k/D")
    if k is not None:
        ax.axvline(k, color="#D55E00", lw=1, label=f"k={k}: E={energy[k - 1]:.3f}")
    ax.set_xlabel("k (controlled directions)")
    ax.set_ylabel("cumulative response energy")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(0.5, d + 0.5)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title or f"response spectrum (D={d})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def read_evals(path: str | Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in (rows[0].keys() if rows else [])}


def plot_curves(
    curves: dict[str, str | Path], path: str | Path, baseline: float | None = None, title: str = ""
) -> None:
    """Success rate vs env steps for several runs (label -> evals.csv), with Wilson bands."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 3.4), dpi=120)
    colors = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000"]
    for i, (label, p) in enumerate(curves.items()):
        e = read_evals(p)
        if not e:
            continue
        c = colors[i % len(colors)]
        ax.plot(e["env_steps"], e["success_rate"], "o-", ms=3, color=c, label=label)
        ax.fill_between(e["env_steps"], e["ci_low"], e["ci_high"], color=c, alpha=0.12)
    if baseline is not None:
        ax.axhline(baseline, color="gray", ls="--", lw=1, label=f"frozen base {baseline:.2f}")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
