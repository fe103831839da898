#!/usr/bin/env bash
# One prepared GPU check (issue 11), meant for a lent accelerator: the GPU tests, then both
# benchmarks on the device, all in under 8 minutes; the tables go to $OUT/device_check.md (or
# docs/device_check.md without $OUT). Nothing is downloaded: the venv must come with the tree.
#   scripts/device_check.sh            env: OUT (folder for the tables), PY (.venv/bin/python)
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUTDIR=${OUT:-docs}
mkdir -p "$OUTDIR"
F="$OUTDIR/device_check.md"
{
  echo "# Device check ($(date -u +%Y-%m-%dT%H:%MZ))"
  echo
  $PY -c "import torch; print('GPU:', torch.cuda.get_device_name() if torch.cuda.is_available() else 'none', '| torch', torch.__version__)"
  echo
  echo '## GPU tests'
  echo '```'
  timeout 180 $PY -m pytest -q tests/test_gpu.py 2>&1 | tail -5
  echo '```'
  echo
  echo '## SAC updates (`python benchmarks/sac.py --device cuda --updates 300 --rounds 1`)'
  echo
  timeout 240 $PY benchmarks/sac.py --device cuda --updates 300 --rounds 1 2>&1 | tail -20
  echo
  echo '## Decode (`python benchmarks/decode.py --device cuda --batches 1 4 16 64 256 1024 4096`)'
  echo
  timeout 120 $PY benchmarks/decode.py --device cuda --repeats 20 --batches 1 4 16 64 256 1024 4096 2>&1 | tail -32
} | tee "$F"
