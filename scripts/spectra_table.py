"""Table of the response spectra under docs/spectra/<task>_<family>/spectrum.json."""

import json
from pathlib import Path

print("| base | D | E(1) | E(2) | E(4) | E(8) | isotropic 8/D | probe s | command |")
print("|---|---|---|---|---|---|---|---|---|")
for p in sorted(Path("docs/spectra").glob("*/spectrum.json")):
    d = json.loads(p.read_text())
    e = d["energy"]
    task, fam = p.parent.name.rsplit("_", 1)
    ck = (
        "" if task == "fetch-pick-place" else f" --checkpoint outputs/bases/{p.parent.name}/best.pt"
    )
    print(
        f"| {p.parent.name} | {d['D']} | {e[0]:.3f} | {e[1]:.3f} | {e[3]:.3f} | {e[7]:.3f} | {8 / d['D']:.3f} | "
        f"{d['seconds']:.2f} | `pss probe --task {task} --family {fam}{ck} --out {p.parent}` |"
    )
