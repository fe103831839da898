"""scripts/campaign.sh, driven by a stand-in for ``pss sweep`` in a scratch git checkout.

The stand-in only plays the sweep's part the script depends on: run folders appear under
``--out``, a finished run has ``done.json``, and the process exits 0 (all finished), 130
(stopped) or 1 (a run failed). What is checked is the script's own behaviour: which runs it
commits, whether it regenerates the report, its exit code, and that a signal to it stops the sweep.
"""

from __future__ import annotations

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
# (an evals.csv, no done.json); then, by FAKE_END: exit 0 (b-s0 finishes too), 1, 130, or wait
# for SIGTERM and exit 130.
FAKE_PSS = r"""#!/usr/bin/env bash
set -u
out=$6
mkdir -p "$out/a-s0" "$out/b-s0"
echo '{"runs": 2}' > "$out/sweep.json"
echo '{}' > "$out/status.json"
echo "env_steps,success_rate" > "$out/a-s0/evals.csv"
echo '{}' > "$out/a-s0/done.json"
echo "env_steps,success_rate" > "$out/b-s0/evals.csv"
echo started > "$CAMPAIGN_TEST_DIR/started"
case "$FAKE_END" in
  ok) echo '{}' > "$out/b-s0/done.json"; sleep 1; exit 0 ;;
  failed) sleep 1; exit 1 ;;
  stopped) sleep 1; exit 130 ;;
  term)
    trap 'echo term > "$CAMPAIGN_TEST_DIR/got_term"; exit 130' TERM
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


def _env(repo: Path, end: str) -> dict[str, str]:
    return {**os.environ, "POLL_S": "1", "FAKE_END": end, "CAMPAIGN_TEST_DIR": str(repo.parent)}


def _run(repo: Path, end: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", "scripts/campaign.sh", "fake"],
        cwd=repo,
        env=_env(repo, end),
        capture_output=True,
        text=True,
        timeout=120,
    )


def _tracked(repo: Path) -> set[str]:
    return set(_git(repo, "ls-files").split())


def _messages(repo: Path) -> list[str]:
    return _git(repo, "log", "--format=%s").splitlines()


def test_a_finished_sweep_commits_every_run_and_regenerates_the_report(checkout):
    res = _run(checkout, "ok")
    assert res.returncode == 0, res.stderr
    tracked = _tracked(checkout)
    assert {"docs/campaign/fake/a-s0/done.json", "docs/campaign/fake/b-s0/done.json"} <= tracked
    assert "docs/campaign.md" in tracked
    assert "Campaign: fake done; report and docs/campaign.md regenerated" in _messages(checkout)


@pytest.mark.parametrize("end,code", [("stopped", 130), ("failed", 1)])
def test_an_unfinished_sweep_commits_only_its_finished_runs_and_leaves_the_report(
    checkout, end, code
):
    res = _run(checkout, end)
    assert res.returncode == code
    assert "ended unfinished" in res.stderr and "rerun to resume" in res.stderr
    tracked = _tracked(checkout)
    assert "docs/campaign/fake/a-s0/done.json" in tracked  # committed as it finished
    assert not [t for t in tracked if t.startswith("docs/campaign/fake/b-s0/")]
    assert "docs/campaign.md" not in tracked
    assert not (checkout / "docs" / "campaign.md").exists()  # the report was not regenerated
    assert not [m for m in _messages(checkout) if "report" in m]
    # the unfinished run is still on disk for the resume
    assert (checkout / "docs" / "campaign" / "fake" / "b-s0" / "evals.csv").exists()


def test_sigterm_to_the_script_stops_the_sweep_and_commits_nothing_unfinished(checkout):
    proc = subprocess.Popen(
        ["bash", "scripts/campaign.sh", "fake"],
        cwd=checkout,
        env=_env(checkout, "term"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not (checkout.parent / "started").exists():
            assert time.monotonic() < deadline, "the stand-in sweep never started"
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.1)
        time.sleep(1.5)  # let the script commit the finished run
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)  # at once, not after a 60 s poll
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert (checkout.parent / "got_term").exists(), "the sweep was not told to stop"
    assert "stopped; rerun the same command to resume" in err
    tracked = _tracked(checkout)
    assert "docs/campaign/fake/a-s0/done.json" in tracked
    assert not [t for t in tracked if t.startswith("docs/campaign/fake/b-s0/")]
    assert not (checkout / "docs" / "campaign.md").exists()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-v"]))
