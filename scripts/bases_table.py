"""The README's table of trained bases from data/*/demos.json and outputs/bases/*/, and of the
bases shipped in src/pss/assets/bases/ from their evaluations in docs/bases/<name>.eval.json
(``pss eval --checkpoint src/pss/assets/bases/<name>.pt --episodes 200 --json``).

    python scripts/bases_table.py [TABLE.md]

With TABLE.md, rows of that file for bases not rebuilt here are kept and the file is rewritten;
without it the table is printed.
"""

import json
import re
import sys
from pathlib import Path

import torch


def split_name(name: str) -> tuple[str, str]:
    """``task_family``, ``task_family_h8`` or ``task_family_visual`` -> (task, "family",
    "family, H = 8" or "family, visual")."""
    m = re.match(r"(.*)_h(\d+)$", name)
    base, suffix = (m.group(1), f", H = {m.group(2)}") if m else (name, "")
    if base.endswith("_visual"):
        base, suffix = base[: -len("_visual")], ", visual (camera + proprioception)"
    task, fam = base.rsplit("_", 1)
    return task, fam + suffix


rows = []
for ev in sorted(Path("outputs/bases").glob("*/eval.json")):
    run = ev.parent
    task, fam = split_name(run.name)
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


def _data_cell(dataset: str | None) -> str:
    p = Path(dataset or "") / "demos.json"
    if not dataset or not p.exists():
        return "300 scripted demos (demonstration table)"
    d = json.loads(p.read_text())
    return (
        f"{d['demonstrations']} scripted demos ({d['transitions']:,} steps, mean length "
        f"{d['mean_length']:.0f})"
    )


ARCH = {
    "fetch-pick-place": "small",
    "robomimic-lift": "lift",
    "robomimic-can": "can",
    "robomimic-square": "square",
}
for ev in sorted(Path("docs/bases").glob("*.eval.json")):
    name = ev.name[: -len(".eval.json")]
    ck = Path("src/pss/assets/bases") / f"{name}.pt"
    if not ck.exists():
        continue  # (a shipped base's row replaces its outputs/bases row: same weights)
    meta = torch.load(ck, map_location="cpu", weights_only=True).get("metadata", {})  # no code run
    task, fam = split_name(name)
    e = json.loads(ev.read_text())
    rows.append(
        f"| {task} | {fam} | {_data_cell(meta.get('dataset'))} | {ARCH.get(task, '?')} | "
        f"{meta.get('epochs_planned', '?')} (best {meta.get('epoch', '?')}) | "
        f"{e['success_rate']:.3f} [{e['ci_low']:.3f}, {e['ci_high']:.3f}] | {e['mean_length']:.0f} | "
        f"`pss eval --checkpoint {ck} --task {task} --episodes {e['episodes']}` (shipped) |"
    )


def key(row: str) -> tuple[str, str]:
    cells = [c.strip() for c in row.strip("|").split("|")]
    return cells[0], cells[1]


head = [
    "| task | family | data | arch | epochs | success (200 ep, Wilson 95%) | mean length | command |",
    "|---|---|---|---|---|---|---|---|",
]
if len(sys.argv) > 1:
    target = Path(sys.argv[1])
    old = target.read_text().splitlines()[2:] if target.exists() else []
    new = {key(r): r for r in rows}
    merged = {key(r): r for r in old if r.startswith("|")}
    merged.update(new)
    target.write_text("\n".join(head + [merged[k] for k in sorted(merged)]) + "\n")
else:
    print("\n".join(head + rows))
