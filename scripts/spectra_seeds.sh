#!/usr/bin/env bash
# Response spectra of the shipped bases over probe seeds (N = 64, delta = 0.05), on the code at
# hand: docs/spectra/<base>/seeds/s<seed>/spectrum.json. Resumable: a seed whose spectrum.json
# exists is skipped. Then `python scripts/spectra_table.py > docs/spectra.md && python
# scripts/fill_docs.py` regenerates the table (mean, std and range over the seeds, with n).
#   scripts/spectra_seeds.sh [SEEDS] [BASES]     e.g. scripts/spectra_seeds.sh "0 1 2 3 4" "fetch-pick-place_diffusion"
set -euo pipefail
cd "$(dirname "$0")/.."
PSS="${PSS:-.venv/bin/pss}"
SEEDS="${1:-0 1 2 3 4}"
BASES="${2:-fetch-pick-place_diffusion fetch-pick-place_flow robomimic-can_diffusion robomimic-can_flow robomimic-lift_diffusion robomimic-lift_flow robomimic-square_diffusion robomimic-square_flow}"
for base in $BASES; do
  task="${base%%_*}"; rest="${base#*_}"; family="${rest%%_*}"  # task_family[_visual]
  for s in $SEEDS; do
    out="docs/spectra/$base/seeds/s$s"
    [ -f "$out/spectrum.json" ] && continue
    echo "[spectra] $base seed $s"
    "$PSS" probe --task "$task" --family "$family" --checkpoint "src/pss/assets/bases/$base.pt" \
      --seed "$s" --out "$out.tmp" --no-progress > /dev/null
    rm -f "$out.tmp/basis.npz" "$out.tmp/spectrum.png"  # the table reads spectrum.json only
    rm -rf "$out"; mv "$out.tmp" "$out"
  done
done
