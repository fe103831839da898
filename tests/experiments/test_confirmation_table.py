"""scripts/confirmation_table.py pairs a run's final window with the frozen base measured on the
same starts only where the base file has every evaluation of the window at its index, env steps
and episode count, as the report does (report/runs.py final_window_base); otherwise it falls
back to the first evaluation's base and says so."""

import csv
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STEPS = [0, 16000, 32000, 48000, 64000]
FIRST_EVAL_BASE = (11, 20, "the first evaluation's starts")


def _script():
    spec = importlib.util.spec_from_file_location(
        "confirmation_table", ROOT / "scripts" / "confirmation_table.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _run(folder: Path, episodes: int = 20) -> Path:
    """A finished run whose i-th evaluation succeeds on i + 1 of ``episodes`` (1, 2, 3, 4, 5):
    the pooled counts name the evaluations pooled."""
    run = folder / "pss-s10"
    run.mkdir(parents=True)
    train = {"seed": 10, "eval_every": 16000, "task": "can", "eval_episodes": episodes,
             "mode": "pss", "family": "flow", "total_env_steps": STEPS[-1]}  # fmt: skip
    (run / "config.json").write_text(json.dumps({"train": train}))
    (run / "done.json").write_text("{}")
    rows = [{"env_steps": s, "success_rate": (i + 1) / episodes, "n_episodes": episodes}
            for i, s in enumerate(STEPS)]  # fmt: skip
    _write_csv(run / "evals.csv", rows)
    (run / "base_eval.json").write_text(json.dumps({"successes": 11, "episodes": 20}))
    return run


def _base_rows(steps=STEPS, episodes: int = 20, shift: int = 0) -> list[dict]:
    """The base succeeds on 3 * (i + 1) % episodes at index i: any three pooled name which."""
    return [{"index": i + shift, "env_steps": s, "n_episodes": episodes,
             "success_rate": (3 * (i + 1) % episodes) / episodes}
            for i, s in enumerate(steps)]  # fmt: skip


@pytest.mark.parametrize("episodes", [20, 10])
def test_a_base_on_the_same_starts_is_paired_on_the_last_three_evaluations(tmp_path, episodes):
    run = _run(tmp_path, episodes)
    _write_csv(tmp_path / "base_by_eval-s10.csv", _base_rows(episodes=episodes))
    got = _script().run_summary(run)
    assert got["final"] == (3 + 4 + 5, 3 * episodes)
    want = sum(3 * (i + 1) % episodes for i in (2, 3, 4))
    assert got["base"] == (want, 3 * episodes, "the final window's starts")


def test_rows_outside_the_window_do_not_matter(tmp_path):
    run = _run(tmp_path)
    rows = _base_rows()
    del rows[0]  # the first evaluation was never measured
    _write_csv(tmp_path / "base_by_eval-s10.csv", rows)
    assert _script().run_summary(run)["base"][2] == "the final window's starts"


@pytest.mark.parametrize(
    "rows",
    [
        pytest.param(_base_rows([0, 8000, 16000, 24000, 32000]), id="another schedule"),
        pytest.param(_base_rows(shift=1), id="the same env steps at other indices"),
        pytest.param(_base_rows()[:4], id="two of the three window evaluations"),
        pytest.param(_base_rows(episodes=10), id="another episode count"),
        pytest.param(
            _base_rows()[:4] + [{**_base_rows()[4], "n_episodes": 10}],
            id="one window evaluation with another episode count",
        ),
        pytest.param(_base_rows()[:4] + [{**_base_rows()[4], "success_rate": "n/a"}], id="damaged"),
    ],
)
def test_a_base_that_is_not_on_the_windows_starts_is_not_paired(tmp_path, rows):
    run = _run(tmp_path)
    _write_csv(tmp_path / "base_by_eval-s10.csv", rows)
    assert _script().run_summary(run)["base"] == FIRST_EVAL_BASE


def test_without_any_base_file_there_is_no_base(tmp_path):
    run = _run(tmp_path)
    (run / "base_eval.json").unlink()
    assert _script().run_summary(run)["base"] is None


def test_an_unfinished_run_is_left_out(tmp_path):
    run = _run(tmp_path)
    (run / "done.json").unlink()
    assert _script().run_summary(run) is None
