"""The committed Can sweeps' collapse, read off their logs (docs/robomimic.md): per run, the
frozen base, the highest evaluation (descriptive: a maximum over 9 noisy evaluations is biased
upwards), the last one, and the learner's temperature, unit-box entropy, Q and critic loss at the
train/* line nearest the highest evaluation and at the end.

    python scripts/collapse_table.py docs/campaign/can-cpu docs/campaign/can-flow-cpu > docs/robomimic_collapse.md
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path


def main(folders: list[str]) -> None:
    print(
        "| sweep | run | base | highest evaluation (env steps) | last evaluation | alpha: there → end "
        "| entropy: there → end | Q: there → end | critic loss: there → end |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for folder in map(Path, folders):
        for run in sorted(p for p in folder.iterdir() if (p / "evals.csv").exists()):
            with open(run / "evals.csv") as f:
                ev = [(int(r["env_steps"]), float(r["success_rate"])) for r in csv.DictReader(f)]
            base = json.loads((run / "base_eval.json").read_text())["success_rate"]
            peak = max(ev[1:], key=lambda x: x[1])
            train = [
                d
                for d in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
                if d.get("event") == "train" and "train/alpha" in d
            ]
            near = min(train, key=lambda d: abs(d["env_steps"] - peak[0]))
            end = train[-1]

            def pair(key: str, nd: int = 2, near=near, end=end) -> str:
                return f"{near[key]:.{nd}f} → {end[key]:.{nd}f}"

            print(
                f"| {folder.name} | {run.name} | {base:.2f} | {peak[1]:.2f} ({peak[0]:,}) | "
                f"{ev[-1][1]:.2f} | {pair('train/alpha')} | {pair('train/entropy', 1)} | "
                f"{pair('train/q', 1)} | {pair('train/critic_loss')} |"
            )


if __name__ == "__main__":
    main(sys.argv[1:])
