"""The README's campaign findings (docs/campaign.md) from the committed campaign summaries:
each of the paper's claims, what this CPU-scale campaign measured (with 95 % bootstrap intervals
over seeds, rliable), and the paper's numbers beside it.

    python scripts/campaign_summary.py [docs/campaign]
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from pss.experiments.report import (
    PAPER_BASIS,
    PAPER_K,
    aggregate,
    curve_metrics,
    load_runs,
    probability_of_improvement,
)

root = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/campaign")
runs, missing = load_runs((root,))
m = {r.path: curve_metrics(r, 5, 0.8) for r in runs}
fetch = [r for r in runs if r.task == "fetch-pick-place"]
groups: dict[str, list] = defaultdict(list)
for r in fetch:
    t = r.train
    key = "full" if r.mode == "full" else f"{t['basis']}-k{t['k']}"
    groups[key].append(r)
finals = {k: [m[r.path].final for r in v if m[r.path].final is not None] for k, v in groups.items()}
agg = aggregate(finals, 2000, 0)


def ci(k: str) -> str:
    a = agg.get(k)
    return (
        f"{a['mean']:.3f} [{a['mean_lo']:.3f}, {a['mean_hi']:.3f}] (n={a['n']})" if a else "not run"
    )


def stable(k: str) -> list:
    return [m[r.path].stable for r in sorted(groups.get(k, []), key=lambda r: r.seed)]


lines = [
    "| the paper's claim | paper (its scale) | this campaign (Fetch pick-and-place, built-in diffusion base, 30k env steps, final-window mean over seeds [95% CI]) | confirmed here? |",
    "|---|---|---|---|",
]
if "full" in agg and "top-k8" in agg:
    p, lo, hi = probability_of_improvement(finals["top-k8"], finals["full"], 2000, 0)
    overlap = agg["top-k8"]["mean_lo"] <= agg["full"]["mean_hi"]
    lines.append(
        f"| PSS ≥ full latent | Diffusion 0.981/0.884/0.878 vs 0.981/0.831/0.716 (Lift/Can/Square) | PSS {ci('top-k8')} vs full {ci('full')}; "
        f"P(PSS > full) = {p:.2f} [{lo:.2f}, {hi:.2f}] | {'yes in the mean, but the intervals overlap' if overlap else 'yes'} |"
    )
if all(k in agg for k in ("top-k8", "random-k8", "least-k8")):
    t, r, le = (agg[k]["mean"] for k in ("top-k8", "random-k8", "least-k8"))
    order = " > ".join(
        k for k, _ in sorted((("top", t), ("random", r), ("least", le)), key=lambda x: -x[1])
    )
    lines.append(
        f"| top > least > random (k = 8) | top {PAPER_BASIS['top']}, least {PAPER_BASIS['least']}, random {PAPER_BASIS['random']} (Diffusion-Square) | "
        f"top {ci('top-k8')}, random {ci('random-k8')}, least {ci('least-k8')}: {order} | "
        f"{'yes' if t > le > r else 'top first, yes; but random beats least here' if t > r > le else 'no'} |"
    )
ks = sorted(int(k.split("-k")[1]) for k in agg if k.startswith("top-k"))
if len(ks) >= 3:
    means = {k: agg[f"top-k{k}"]["mean"] for k in ks}
    best = max(means, key=means.get)
    mono = all(means[a] <= means[b] for a, b in zip(ks, ks[1:], strict=False)) or all(
        means[a] >= means[b] for a, b in zip(ks, ks[1:], strict=False)
    )
    lines.append(
        "| the k sweep is non-monotone, peaking near 8 | "
        + ", ".join(f"k={k} {v}" for k, v in PAPER_K.items())
        + " (Diffusion-Square, D = 28) | "
        + ", ".join(f"k={k} {ci(f'top-k{k}')}" for k in ks)
        + f" (D = 16) | peak at k = {best}; {'monotone' if mono else 'non-monotone'}"
        + (
            ""
            if mono
            else "".join(
                f", but k = {k}'s interval overlaps the peak's"
                for k in ks
                if k != best and agg[f"top-k{k}"]["mean_hi"] >= agg[f"top-k{best}"]["mean_lo"]
            )
        )
        + (" (k = 16 = D steers the whole latent in the response basis)" if 16 in ks else "")
        + " |"
    )
if "full" in groups and "top-k8" in groups:
    a, b = stable("top-k8"), stable("full")
    inf = float("inf")
    wins = sum(
        (x if x is not None else inf) < (y if y is not None else inf)
        for x, y in zip(a, b, strict=False)
    )
    ties = sum(
        (x if x is not None else inf) == (y if y is not None else inf)
        for x, y in zip(a, b, strict=False)
    )
    lines.append(
        f"| PSS reaches stable-80 earlier | earlier in all four non-ceiling pairs, the same checkpoint in the ceiling one | PSS {a}, full {b} env steps (per seed) | "
        f"earlier on {wins} of {len(a)} seeds{f', tied on {ties}' if ties else ''} |"
    )
late = {
    k: np.mean([m[r.path].late_std for r in v])
    for k, v in groups.items()
    if k in ("full", "top-k8")
}
if late:
    lines.append(
        f"| PSS varies less late in training | lower late std in four of five pairs, fewer regressions in all five | late std PSS {late.get('top-k8', float('nan')):.3f}, full {late.get('full', float('nan')):.3f}; "
        f"regressions PSS {sum(m[r.path].regressions for r in groups.get('top-k8', []))}, full {sum(m[r.path].regressions for r in groups.get('full', []))} | both are small at this scale |"
    )
can = [r for r in runs if r.task == "robomimic-can"]
extra = []
if can:
    extra.append(f"`can-main`: {len(can)} run(s) under `docs/campaign/can-main` (see the report).")
if missing:
    extra.append(
        f"Missing runs (listed by a sweep, never run): {', '.join(x['run'] + ' (' + x['sweep'] + ')' for x in missing)}."
    )
base = [r.base_rate for r in fetch if r.base_rate is not None]
text = (
    "\n".join(lines)
    + "\n\n"
    + (
        f"Setting: the frozen base scores {np.mean(base):.2f} on the first evaluation's episodes (mean over seeds); "
        f"every run is 30k env steps of the Fetch preset (256×3 LayerNorm+Tanh SAC, 8 gradient steps per vector step of "
        f"4 envs) with a 100-episode evaluation every 3k steps; seeds 0, 1, 2. Full tables, curves and provenance: "
        f"`docs/campaign/report/report.md` (`pss report docs/campaign --out docs/campaign/report`)."
    )
    + ("\n\n" + " ".join(extra) if extra else "")
    + "\n"
)
Path("docs/campaign.md").write_text(text)
print(text)
