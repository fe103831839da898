"""Table of the scripted demonstration sets under data/*/demos.json (issue 3, item 5)."""

import json
from pathlib import Path

print(
    "| task | demos | transitions | mean length (RoboMimic MH) | ratio | attempts | per-operator success rate / mean length | command |"
)
print("|---|---|---|---|---|---|---|---|")
for p in sorted(Path("data").glob("*/demos.json")):
    d = json.loads(p.read_text())
    ref = d.get("reference_mean_length")
    ops = ", ".join(
        f"{k} {v['success_rate']:.2f}/{v['mean_length']:.0f}"
        for k, v in d["operators"].items()
        if v["mean_length"]
    )
    print(
        f"| {d['task']} | {d['demonstrations']} | {d['transitions']:,} | {d['mean_length']:.0f} ({ref or '–'}) | "
        f"{(d['mean_length'] / ref) if ref else float('nan'):.2f} | {d['attempts']} | {ops} | "
        f"`pss demos --task {d['task']} --episodes 300 --out {p.parent}` |"
    )
