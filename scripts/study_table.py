"""Table + figure of a folder of runs (RUN_ROOT/<mode>-s<seed>/): per run the curve, the final
success with its interval, the frozen base on the same episode seeds, and what explains the
outcome (critic loss, entropy, temperature, Q at the end of training).

    python scripts/study_table.py RUN_ROOT [--figure docs/cpu_study.png]
"""

import argparse
import csv
import json
from pathlib import Path

from pss.utils.figures import plot_curves
from pss.utils.stats import final_window_mean

ap = argparse.ArgumentParser()
ap.add_argument("root")
ap.add_argument("--figure", default="docs/cpu_study.png")
args = ap.parse_args()
root = Path(args.root)
runs = sorted(p for p in root.iterdir() if (p / "evals.csv").exists())
print(
    f"Runs under `{root}` (one line each; evaluations of the stochastic actor; the base is the frozen policy "
    "with prior noise on the first evaluation's episode seeds).\n"
)
print(
    "| run | mode | seed | success by evaluation | final [95% CI] | mean of last 3 | base | "
    "critic loss | entropy | α | Q | wall min |"
)
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
curves = {}
for r in runs:
    cfg = json.loads((r / "config.json").read_text())["train"]
    rows = list(csv.DictReader(open(r / "evals.csv")))
    rates = [float(x["success_rate"]) for x in rows]
    last = rows[-1]
    base = (
        json.loads((r / "base_eval.json").read_text())["success_rate"]
        if (r / "base_eval.json").exists()
        else float("nan")
    )
    tr = [
        json.loads(x)
        for x in open(r / "metrics.jsonl")
        if '"train"' in x and "train/critic_loss" in x
    ]
    t = tr[-1] if tr else {}
    print(
        f"| {r.name} | {cfg['mode']} | {cfg['seed']} | {' → '.join(f'{x:.2f}' for x in rates)} | "
        f"{float(last['success_rate']):.2f} [{float(last['ci_low']):.2f}, {float(last['ci_high']):.2f}] | "
        f"{final_window_mean(rates, 3):.3f} | {base:.2f} | "
        f"{t.get('train/critic_loss', float('nan')):.3f} | {t.get('train/entropy', float('nan')):.2f} | "
        f"{t.get('train/alpha', float('nan')):.3f} | {t.get('train/q', float('nan')):.2f} | {float(last['wall_s']) / 60:.1f} |"
    )
    curves[f"{cfg['mode']} s{cfg['seed']}"] = r / "evals.csv"
if curves:
    plot_curves(curves, args.figure, title=f"{root.name}: PSS vs full latent")
    print(f"\nFigure: `{args.figure}`.")
