"""Table of the scripted demonstration sets under data/*/demos.json (issue 3, item 5).

    python scripts/demos_table.py [TABLE.md]

With TABLE.md, that file's rows for sets not present under data/ are kept (a machine that
regenerated only some tasks updates only their rows); without it the table is printed.
"""

import json
import sys
from pathlib import Path

HEAD = [
    "| task | demos | transitions | mean length (RoboMimic MH) | ratio | attempts | per-operator success rate / mean length | command |",
    "|---|---|---|---|---|---|---|---|",
]
rows = {}
for p in sorted(Path("data").glob("*/demos.json")):
    d = json.loads(p.read_text())
    ref = d.get("reference_mean_length")
    ops = ", ".join(
        f"{k} {v['success_rate']:.2f}/{v['mean_length']:.0f}"
        for k, v in d["operators"].items()
        if v["mean_length"]
    )
    rows[d["task"]] = (
        f"| {d['task']} | {d['demonstrations']} | {d['transitions']:,} | {d['mean_length']:.0f} ({ref or '–'}) | "
        f"{(d['mean_length'] / ref) if ref else float('nan'):.2f} | {d['attempts']} | {ops} | "
        f"`pss demos --task {d['task']} --episodes 300 --out {p.parent}` |"
    )
if len(sys.argv) > 1:
    target = Path(sys.argv[1])
    old = (
        {
            ln.split("|")[1].strip(): ln
            for ln in target.read_text().splitlines()[2:]
            if ln.startswith("|")
        }
        if target.exists()
        else {}
    )
    old.update(rows)
    target.write_text("\n".join(HEAD + [old[k] for k in sorted(old)]) + "\n")
else:
    print("\n".join(HEAD + list(rows.values())))
