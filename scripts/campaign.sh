#!/usr/bin/env bash
# The CPU-scale campaign through the resumable sweep: each sweep two runs at a time, each run's
# small summaries (config.json, evals.csv, metrics.jsonl, spectra, figures; never replay or
# checkpoints: docs/campaign/.gitignore) committed as soon as the run finishes, the report and
# docs/campaign.md regenerated after every sweep. Kill it and rerun it: finished runs are
# skipped, killed runs resume from their checkpoints.
#   scripts/campaign.sh [SWEEP ...]     default: can-cpu fetch-main fetch-k fetch-basis fetch-timelimit
#   env: WORKERS (2); FRESH="fetch-main ..." removes those sweep folders first (a rerun on new code);
#        CAMPAIGN_ROOT: the checkout whose docs/campaign receives the results (default: this one);
#        POLL_S (60): seconds between looks for newly finished runs.
# A sweep that ends unfinished (stopped, or a run failed) ends the campaign with the sweep's exit
# code: its finished runs are committed, its report is not regenerated, and no unfinished run is
# committed. SIGTERM or Ctrl-C on this script stops the running sweep the same way (its runs
# resume when the script is rerun).
#   To run a fixed revision while the checkout changes: git worktree add --detach /tmp/code REV, then
#   CAMPAIGN_ROOT=$PWD PYTHONPATH=/tmp/code/src bash /tmp/code/scripts/campaign.sh ...
set -uo pipefail
cd "${CAMPAIGN_ROOT:-$(dirname "$0")/..}" || exit 2
WORKERS=${WORKERS:-2}
POLL_S=${POLL_S:-60}
pid=      # the running sweep
sleeper=  # the watcher's current sleep
SWEEPS=("$@")
[ ${#SWEEPS[@]} -eq 0 ] && SWEEPS=(can-cpu fetch-main fetch-k fetch-basis fetch-timelimit)

commit() { # message, paths...: commit only these paths (other staged work is left alone)
  local msg=$1 p err
  shift
  local paths=()
  for p in "$@"; do # `git add` refuses the whole call for one path that neither exists nor is tracked
    if [ -e "$p" ] || git ls-files --error-unmatch -- "$p" >/dev/null 2>&1; then paths+=("$p"); fi
  done
  [ ${#paths[@]} -eq 0 ] && return 0
  for _ in 1 2 3 4 5 6 7 8; do
    if err=$(git add -A -- "${paths[@]}" 2>&1); then
      git diff --cached --quiet -- "${paths[@]}" && return 0
      err=$(git commit -q -m "$msg" -- "${paths[@]}" 2>&1) && return 0
    fi
    [ -e "$(git rev-parse --git-dir)/index.lock" ] || break # only a held lock is worth waiting for
    sleep 7
  done
  echo "campaign: could not commit ${paths[*]}: $err" >&2
}

committed() { # run folder: its done.json is committed and nothing in it differs from HEAD
  git ls-files --error-unmatch -- "$1/done.json" >/dev/null 2>&1 && [ -z "$(git status --porcelain -- "$1")" ]
}

look() { # sweep: commit each finished run not yet committed (seen: the runs this start committed)
  local sw=$1 d run
  for d in docs/campaign/"$sw"/*/done.json; do
    [ -f "$d" ] || continue
    run=$(dirname "$d")
    [ -n "${seen[$run]:-}" ] && continue
    seen[$run]=1
    commit "Campaign $sw: $(basename "$run") finished" "$run" "docs/campaign/$sw/status.json" "docs/campaign/$sw/sweep.json"
  done
}

declare -A seen=()
watch() { # sweep: commit each run of the sweep as it finishes, while the sweep ($pid) runs
  local sw=$1 d alive=1
  seen=()
  for d in docs/campaign/"$sw"/*/done.json; do # finished and committed before this start
    [ -f "$d" ] && committed "$(dirname "$d")" && seen[$(dirname "$d")]=1
  done
  while [ "$alive" = 1 ]; do
    kill -0 "$pid" 2>/dev/null || alive=0 # one more look once the sweep has ended
    if [ "$alive" = 1 ]; then
      sleep "$POLL_S" &
      sleeper=$!
      wait "$sleeper" # (not a bare sleep: a signal to this script is handled at once, not after it)
      sleeper=
    fi
    look "$sw"
  done
}

stop() { # the sweep stops its runs (they checkpoint), then exits; this script follows it
  trap - TERM INT
  [ -n "$sleeper" ] && kill "$sleeper" 2>/dev/null # it would hold this script's output open
  if [ -n "$pid" ]; then
    kill -TERM "$pid" 2>/dev/null
    wait "$pid" 2>/dev/null
    look "$sw" # runs that finished since the last look
  fi
  echo "campaign: stopped; rerun the same command to resume" >&2
  exit 130
}
trap stop TERM INT

for sw in ${FRESH:-}; do
  rm -rf "docs/campaign/$sw"
  commit "Campaign: remove $sw's runs of an older code revision (rerun on the current code)" "docs/campaign/$sw"
done
for sw in "${SWEEPS[@]}"; do
  .venv/bin/pss sweep "$sw" --workers "$WORKERS" --out "docs/campaign/$sw" --no-progress &
  pid=$!
  watch "$sw"
  wait "$pid"
  rc=$?
  pid=
  if [ "$rc" -ne 0 ]; then # unfinished: a partial report, or a commit of unfinished runs, would mislead
    echo "campaign: sweep $sw ended unfinished (exit $rc); its finished runs are committed, the report is unchanged; rerun to resume" >&2
    exit "$rc"
  fi
  .venv/bin/python scripts/campaign_summary.py >/dev/null 2>&1 || true
  commit "Campaign: $sw done; report and docs/campaign.md regenerated" docs/campaign docs/campaign.md
done
