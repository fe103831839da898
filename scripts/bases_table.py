"""Print the README's table of trained bases from data/*/demos.json and outputs/bases/*/."""

import json
from pathlib import Path

rows = []
for ev in sorted(Path("outputs/bases").glob("*/eval.json")):
    run = ev.parent
    task, fam = run.name.rsplit("_", 1)
    try:
        e = json.loads(ev.read_text())
    except json.JSONDecodeError:
        continue
    cfg = json.loads((run / "config.json").read_text())
    summ = json.loads((run / "summary.json").read_text())
    demos = json.loads((Path(cfg["pretrain"]["data"]) / "demos.json").read_text())
    rows.append(
        f"| {task} | {fam} | {demos['demonstrations']} scripted demos ({demos['transitions']:,} steps, mean length "
        f"{demos['mean_length']:.0f}) | {cfg['pretrain']['arch']} | {cfg['pretrain']['epochs']} (best {summ['best_epoch']}) | "
        f"{e['success_rate']:.3f} [{e['ci_low']:.3f}, {e['ci_high']:.3f}] | {e['mean_length']:.0f} | "
        f"`pss eval --checkpoint {run}/best.pt --task {task} --episodes {e['episodes']}` |"
    )
print(
    "| task | family | data | arch | epochs | success (200 ep, Wilson 95%) | mean length | command |"
)
print("|---|---|---|---|---|---|---|---|")
print("\n".join(rows))
