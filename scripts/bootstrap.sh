#!/usr/bin/env bash
# Create or reuse the project's virtual environment and install PSS with the given extras.
#   scripts/bootstrap.sh [EXTRAS]        e.g. scripts/bootstrap.sh dev,robomimic,fetch
# Idempotent: a stamp file records what was installed; a second run with the same
# pyproject.toml and extras installs nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${PSS_VENV:-.venv}"
EXTRAS="${1:-fetch}"
PYTHON="${PYTHON:-python3}"

if [ ! -x "$VENV/bin/python" ]; then
  echo "[bootstrap] creating virtual environment $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PY="$VENV/bin/python"
PIP=("$PY" -m pip --disable-pip-version-check -q)

stamp="$VENV/.pss-stamp"
CONSTRAINTS=""  # a plain string: an empty array under `set -u` aborts bash before 4.4 (macOS)
# the tests' numerical stack is held at the versions the behaviour reference was written with
case ",$EXTRAS," in *,dev,*) CONSTRAINTS=scripts/constraints-dev.txt ;; esac
want="$(cat pyproject.toml $CONSTRAINTS | sha256sum | cut -c1-16) extras=$EXTRAS"
if [ -f "$stamp" ] && grep -qxF "$want" "$stamp"; then
  exit 0
fi

# PyTorch first: the CPU build 2.13.0 lies on this machine's disk; a bare 'torch' would pull a
# multi-GB CUDA build. Where 2.13.0 is not available, the project's range decides.
if ! "$PY" -c "import torch" >/dev/null 2>&1; then
  echo "[bootstrap] installing torch==2.13.0"
  "${PIP[@]}" install "torch==2.13.0" || echo "[bootstrap] torch==2.13.0 unavailable; using the project's torch range"
fi
echo "[bootstrap] installing pss[$EXTRAS]"
"${PIP[@]}" install -e ".[$EXTRAS]" ${CONSTRAINTS:+-c "$CONSTRAINTS"}
echo "$want" >> "$stamp"
