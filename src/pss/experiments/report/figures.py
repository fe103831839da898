"""The report's figures, in the one PSS figure style (``pss.utils.figures``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pss.experiments.report.runs import Run
from pss.experiments.report.stats import Interval, curve_band
from pss.utils.figures import MODE_COLORS, PALETTE, pyplot, save


def fig_spectra(spectra: list[dict], path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.4, 3.6))
    dmax = 1
    for i, s in enumerate(spectra):
        e = np.asarray(s["energy"])
        d = len(e)
        dmax = max(dmax, d)
        ls = "-" if s.get("family") == "diffusion" else "--"
        ax.plot(
            np.arange(1, d + 1),
            e,
            ls,
            marker="o",
            ms=2.5,
            color=PALETTE[i % len(PALETTE)],
            label=f"{s.get('task', '?')} {s.get('family', '?')} (D={d}, E(8)={e[min(7, d - 1)]:.3f})",
        )
        ax.plot([0, d], [0, 1], ":", color="gray", lw=0.8)
    ax.axvline(8, color="gray", lw=0.8)
    ax.text(8.25, 0.62, "k = 8", fontsize=7, color="gray", va="center")
    ax.set_xlabel("k (controlled directions)")
    ax.set_ylabel("E(k), cumulative response energy")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(0.5, dmax + 0.5)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc="lower right", bbox_to_anchor=(1.0, 0.02))
    ax.set_title("decoder-response spectra (dotted: isotropic k/D)", fontsize=9)
    save(fig, path)


def fig_curves(groups: dict[str, list[Run]], path: Path, title: str, reps: int, seed: int) -> None:
    """Per condition: a thin line per seed, the mean over seeds in bold and its 95 % band
    (Student-t below 10 seeds, a bootstrap from 10 on; the legend names it and n)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 3.7))
    base = [r.base_rate for rs in groups.values() for r in rs if r.base_rate is not None]
    method = ""
    for i, (label, rs) in enumerate(groups.items()):
        c = (
            MODE_COLORS.get(rs[0].mode, PALETTE[i % len(PALETTE)])
            if len(groups) <= 2
            else PALETTE[i % len(PALETTE)]
        )
        n = min(len(r.steps) for r in rs)
        for r in rs:
            ax.plot(r.steps, r.rates, "-", lw=0.6, alpha=0.4, color=c)
        if n:
            mean, lo, hi, method = curve_band([r.rates[:n] for r in rs], reps, seed)
            x = rs[0].steps[:n]
            ax.plot(x, mean, "-", lw=2.2, color=c, label=f"{label} (n={len(rs)})")
            if len(rs) > 1:  # a success rate lies in [0, 1]: so does its band, drawn
                ax.fill_between(x, np.clip(lo, 0, 1), np.clip(hi, 0, 1), color=c, alpha=0.18)
    if base:
        ax.axhline(
            float(np.mean(base)),
            color="gray",
            ls="--",
            lw=1,
            label=f"frozen base {np.mean(base):.2f}",
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(
        title + (f"\nthin: seeds; bold: mean; band: {method} 95% CI" if method else ""), fontsize=8
    )
    save(fig, path)


def fig_bars(
    labels: list[str],
    ivs: dict[str, Interval | None],
    path: Path,
    title: str,
    xlabel: str,
    values: dict[str, list[float]] | None = None,
    base: float | None = None,
) -> None:
    """Final-window means per condition with their labelled 95 % intervals and every seed as a
    dot (the paper's numbers go in a table beside it: another task and D); ``base``, the frozen
    base's mean success over the runs' own base evaluations, as a dashed line."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.5))
    x = np.arange(len(labels))
    means = [ivs[k].mean if ivs.get(k) else np.nan for k in labels]
    lo = [ivs[k].mean - ivs[k].lo if ivs.get(k) and ivs[k].lo is not None else 0 for k in labels]
    hi = [ivs[k].hi - ivs[k].mean if ivs.get(k) and ivs[k].hi is not None else 0 for k in labels]
    methods = sorted({ivs[k].label for k in labels if ivs.get(k)})
    ax.bar(x, means, 0.55, color=PALETTE[0], alpha=0.85, label="mean")
    ax.errorbar(x, means, yerr=[lo, hi], fmt="none", ecolor="black", capsize=4, label="95% CI")
    for i, k in enumerate(labels):
        v = (values or {}).get(k) or []
        if v:
            jitter = np.linspace(-0.12, 0.12, len(v)) if len(v) > 1 else [0.0]
            ax.plot(
                i + np.asarray(jitter),
                v,
                "o",
                ms=3,
                color=PALETTE[1],
                label="seeds" if i == 0 else None,
            )
    if base is not None and np.isfinite(base):
        ax.axhline(base, color="grey", ls="--", lw=1, label=f"frozen base {base:.2f}")
    ax.set_xticks(x, labels)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("final-window success")
    ax.set_ylim(0, 1.12)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, loc="upper left", ncol=3)
    ax.set_title(title + ("\n" + "; ".join(methods) if methods else ""), fontsize=8)
    save(fig, path)
