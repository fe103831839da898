"""scripts/confirmation_table.py pairs a run's final window with the frozen base measured on the
same starts only where the base file has the window's index, env steps and episode count, as
the report does (report/runs.py final_window_base); otherwise it falls back to the first
evaluation's base and says so."""

import csv
import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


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


def _run(folder: Path, steps: list[int], episodes: int = 20) -> Path:
    run = folder / "pss-s10"
    run.mkdir(parents=True)
    train = {"seed": 10, "eval_every": 16000, "task": "can", "eval_episodes": episodes,
             "mode": "pss", "family": "flow", "total_env_steps": steps[-1]}  # fmt: skip
    (run / "config.json").write_text(json.dumps({"train": train}))
    (run / "done.json").write_text("{}")
    rows = [{"env_steps": s, "success_rate": 0.5, "n_episodes": episodes} for s in steps]
    _write_csv(run / "evals.csv", rows)
    (run / "base_eval.json").write_text(json.dumps({"successes": 11, "episodes": 20}))
    return run


STEPS = [0, 16000, 32000, 48000]


def _base_rows(steps: list[int], episodes: int = 20) -> list[dict]:
    # success 0.25 on every evaluation: 5 of 20
    return [{"index": i, "env_steps": s, "success_rate": 0.25, "n_episodes": episodes}
            for i, s in enumerate(steps)]  # fmt: skip


def test_a_base_on_the_same_starts_is_paired(tmp_path):
    run = _run(tmp_path, STEPS)
    _write_csv(tmp_path / "base_by_eval-s10.csv", _base_rows(STEPS))
    got = _script().run_summary(run)
    assert got["final"] == (30, 60)
    assert got["base"] == (15, 60, "the final window's starts")


def test_a_base_measured_at_other_env_steps_is_not_paired(tmp_path):
    run = _run(tmp_path, STEPS)
    # same indices, another schedule: the starts differ, so the file must not pair
    _write_csv(tmp_path / "base_by_eval-s10.csv", _base_rows([0, 8000, 16000, 24000]))
    got = _script().run_summary(run)
    assert got["base"] == (11, 20, "the first evaluation's starts")


def test_a_base_with_another_episode_count_is_not_paired(tmp_path):
    run = _run(tmp_path, STEPS)
    _write_csv(tmp_path / "base_by_eval-s10.csv", _base_rows(STEPS, episodes=10))
    got = _script().run_summary(run)
    assert got["base"] == (11, 20, "the first evaluation's starts")


def test_an_unfinished_run_is_left_out(tmp_path):
    run = _run(tmp_path, STEPS)
    (run / "done.json").unlink()
    assert _script().run_summary(run) is None
