"""scripts/campaign.sh, driven by a stand-in for ``pss sweep`` in a scratch git checkout.

The stand-in only plays the sweep's part the script depends on: run folders appear under
``--out``, a finished run has ``done.json``, and the process exits 0 (all finished), 130
(stopped) or 1 (a run failed). What is checked is the script's own behaviour: which runs it
commits, whether it regenerates the report, its exit code, and that a signal to it stops the sweep.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    shutil.which("git") is None or shutil.which("bash") is None, reason="needs git and bash"
)

# `pss sweep NAME --workers N --out DIR --no-progress`: run a-s0 finishes, b-s0 is left part-way
# (an evals.csv, no done.json); then, by FAKE_END:
#   ok: b-s0 finishes too, exit 0;  failed / stopped: exit 1 / 130 a second later;
#   late: a-s0 finishes only just before the exit 1 (after the watcher's first check);
#   term: wait for SIGTERM, then (like the real sweep, which waits for its runs) take half a
#         second, during which run c-s0 finishes, and exit 130.
# FAKE_NO_STATUS: no status.json (a path the script's commit must do without).
FAKE_PSS = r"""#!/usr/bin/env bash
set -u
out=$6
mkdir -p "$out/a-s0" "$out/b-s0"
echo '{"runs": 3}' > "$out/sweep.json"
[ -n "${FAKE_NO_STATUS:-}" ] || echo '{}' > "$out/status.json"
echo "env_steps,success_rate" > "$out/a-s0/evals.csv"
[ "$FAKE_END" = late ] || echo '{}' > "$out/a-s0/done.json"
echo "env_steps,success_rate" > "$out/b-s0/evals.csv"
echo started > "$CAMPAIGN_TEST_DIR/started"
case "$FAKE_END" in
  ok) echo '{}' > "$out/b-s0/done.json"; sleep 1; exit 0 ;;
  failed) sleep 1; exit 1 ;;
  stopped) sleep 1; exit 130 ;;
  late) sleep 0.5; echo '{}' > "$out/a-s0/done.json"; exit 1 ;;
  term)
    trap 'sleep 0.5; mkdir -p "$out/c-s0"; echo "{}" > "$out/c-s0/done.json"; exit 130' TERM
    for _ in $(seq 600); do sleep 0.1; done
    exit 0 ;;
esac
"""

# `python scripts/campaign_summary.py`: the report, regenerated
FAKE_PYTHON = """#!/usr/bin/env bash
echo "report of $(ls docs/campaign/fake | tr '\\n' ' ')" > docs/campaign.md
"""


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=repo, check=True, capture_output=True, text=True
    ).stdout


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    (repo / ".venv" / "bin").mkdir(parents=True)
    (repo / "docs" / "campaign").mkdir(parents=True)
    shutil.copy(ROOT / "scripts" / "campaign.sh", repo / "scripts" / "campaign.sh")
    for name, text in (("pss", FAKE_PSS), ("python", FAKE_PYTHON)):
        p = repo / ".venv" / "bin" / name
        p.write_text(text)
        p.chmod(0o755)
    (repo / ".gitignore").write_text("/.venv/\n")
    _git(repo, "init", "-q")
    _git(repo, "config", "user.email", "test@example.com")
    _git(repo, "config", "user.name", "test")
    _git(repo, "add", "-A")
    _git(repo, "commit", "-q", "-m", "start")
    return repo


def _env(repo: Path, end: str, poll_s: int = 1, **extra: str) -> dict[str, str]:
    return {
        **os.environ,
        "POLL_S": str(poll_s),
        "FAKE_END": end,
        "CAMPAIGN_TEST_DIR": str(repo.parent),
        **extra,
    }


def _start(repo: Path, env: dict[str, str], err: Path) -> subprocess.Popen:
    # its own process group, so that a failing test can end the stand-in and the sleeps too
    with open(err, "w") as f:
        return subprocess.Popen(
            ["bash", "scripts/campaign.sh", "fake"],
            cwd=repo,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=f,
            start_new_session=True,
        )


def _end_group(proc: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _run(repo: Path, end: str, **extra: str) -> tuple[int, str]:
    err = repo.parent / "stderr.txt"
    proc = _start(repo, _env(repo, end, **extra), err)
    try:
        proc.wait(timeout=120)
    finally:
        _end_group(proc)
    return proc.returncode, err.read_text()


def _tracked(repo: Path) -> set[str]:
    return set(_git(repo, "ls-files").split())


def _messages(repo: Path) -> list[str]:
    return _git(repo, "log", "--format=%s").splitlines()


def test_a_finished_sweep_commits_every_run_and_regenerates_the_report(checkout):
    rc, err = _run(checkout, "ok")
    assert rc == 0, err
    tracked = _tracked(checkout)
    assert {"docs/campaign/fake/a-s0/done.json", "docs/campaign/fake/b-s0/done.json"} <= tracked
    assert "docs/campaign.md" in tracked
    assert "Campaign: fake done; report and docs/campaign.md regenerated" in _messages(checkout)


@pytest.mark.parametrize("end,code", [("stopped", 130), ("failed", 1), ("late", 1)])
def test_an_unfinished_sweep_commits_only_its_finished_runs_and_leaves_the_report(
    checkout, end, code
):
    rc, err = _run(checkout, end)
    assert rc == code, err
    assert "ended unfinished" in err and "rerun to resume" in err
    tracked = _tracked(checkout)
    # committed as it finished ("late": just before the sweep ended)
    assert "docs/campaign/fake/a-s0/done.json" in tracked
    assert not [t for t in tracked if t.startswith("docs/campaign/fake/b-s0/")]
    assert "docs/campaign.md" not in tracked
    assert not (checkout / "docs" / "campaign.md").exists()  # the report was not regenerated
    assert not [m for m in _messages(checkout) if "report" in m]
    # the unfinished run is still on disk for the resume
    assert (checkout / "docs" / "campaign" / "fake" / "b-s0" / "evals.csv").exists()


def test_a_run_finished_but_not_committed_by_an_earlier_start_is_committed_now(checkout):
    old = checkout / "docs" / "campaign" / "fake" / "old-s0"
    old.mkdir(parents=True)
    (old / "done.json").write_text("{}")  # e.g. the earlier start was killed before its look
    rc, err = _run(checkout, "stopped")
    assert rc == 130, err
    assert "docs/campaign/fake/old-s0/done.json" in _tracked(checkout)
    assert "Campaign fake: old-s0 finished" in _messages(checkout)


def test_a_missing_status_file_does_not_hold_up_the_commit(checkout):
    t0 = time.monotonic()
    rc, err = _run(checkout, "stopped", FAKE_NO_STATUS="1")
    assert rc == 130, err
    assert "docs/campaign/fake/a-s0/done.json" in _tracked(checkout)
    assert time.monotonic() - t0 < 30  # no retrying as if the index were locked
    assert "could not commit" not in err


def test_sigterm_to_the_script_stops_the_sweep_at_once_and_commits_what_finished(checkout):
    # a 60 s poll, as in real use: the signal must not wait for it, and the runs that finished
    # since the last look (a-s0 before the signal, c-s0 while the sweep stopped) are committed
    err_file = checkout.parent / "stderr.txt"
    proc = _start(checkout, _env(checkout, "term", poll_s=60), err_file)
    try:
        deadline = time.monotonic() + 60
        while not (checkout.parent / "started").exists():
            assert time.monotonic() < deadline, "the stand-in sweep never started"
            assert proc.poll() is None, err_file.read_text()
            time.sleep(0.1)
        time.sleep(0.5)  # the script is in its first (60 s) sleep
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        assert time.monotonic() - t0 < 15
    finally:
        _end_group(proc)
    err = err_file.read_text()
    assert proc.returncode == 130, err
    assert "stopped; rerun the same command to resume" in err
    tracked = _tracked(checkout)
    assert "docs/campaign/fake/a-s0/done.json" in tracked
    assert "docs/campaign/fake/c-s0/done.json" in tracked  # after the wait for the sweep
    assert not [t for t in tracked if t.startswith("docs/campaign/fake/b-s0/")]
    assert not (checkout / "docs" / "campaign.md").exists()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-v"]))
