"""Table of the shipped bases' response spectra over probe seeds (docs/spectra.md): for each
base, E(1), E(8) and the top eigenvalue lambda_1 as the mean over the seeds that
scripts/spectra_seeds.sh probed, with the sample std, the range and n. The probe seed picks the
64 probe states (rollouts of the frozen base with prior noise) and their base noises, so the
spread over seeds is the probe's own sampling spread. Bases without seed runs fall back to the
single spectrum in docs/spectra/<base>/spectrum.json, marked n=1.

    python scripts/spectra_table.py > docs/spectra.md
"""

import json
from pathlib import Path

import numpy as np


def _cell(xs: list[float]) -> str:
    x = np.asarray(xs, float)
    if len(x) == 1:
        return f"{x[0]:.3f}"
    return f"{x.mean():.3f} ± {x.std(ddof=1):.3f} ({x.min():.3f}–{x.max():.3f})"


def main() -> None:
    print(
        "Mean ± sample std (range) over the probe seeds, n seeds per base; E(k) is the cumulative "
        "response energy, λ1 the top eigenvalue of the response Gram matrix."
    )
    print()
    print("| base | D | n (seeds) | E(1) | E(8) | λ1 | isotropic 8/D | probe s (mean) | command |")
    print("|---|---|---|---|---|---|---|---|---|")
    root = Path("docs/spectra")
    bases = {p.parent for p in root.glob("*/spectrum.json")} | {
        p.parent for p in root.glob("*/seeds")
    }
    for base in sorted(bases):
        files = sorted((base / "seeds").glob("s*/spectrum.json"))
        seeds = [int(p.parent.name[1:]) for p in files]
        stale = not files
        if stale:  # not yet probed over seeds on the current code: the committed spectrum
            files, seeds = [base / "spectrum.json"], [0]
        ds = [json.loads(p.read_text()) for p in files]
        D = ds[0]["D"]
        s_text = f"{min(seeds)}–{max(seeds)}" if len(seeds) > 1 else str(seeds[0])
        cmd = f'scripts/spectra_seeds.sh "{" ".join(map(str, sorted(seeds)))}" {base.name}'
        print(
            f"| {base.name} | {D} | {len(ds)} (seed {s_text}{', committed earlier' if stale else ''}) | "
            f"{_cell([d['energy'][0] for d in ds])} | "
            f"{_cell([d['energy'][7] for d in ds])} | {_cell([d['eigenvalues'][0] for d in ds])} | "
            f"{8 / D:.3f} | {np.mean([d['seconds'] for d in ds]):.2f} | `{cmd}` |"
        )


if __name__ == "__main__":
    main()
