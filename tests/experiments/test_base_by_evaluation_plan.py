"""scripts/base_by_evaluation.py --planned: the evaluations a run's configuration plans, in the
runner's index order, so the base on a final window's starts can be measured before the run
gets there."""

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import pytest

ROOT = Path(__file__).resolve().parents[2]


def planned_steps():
    spec = importlib.util.spec_from_file_location(
        "base_by_evaluation", ROOT / "scripts" / "base_by_evaluation.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.planned_steps


@pytest.mark.parametrize(
    "at_start,want",
    [
        (True, [0, 16000, 32000, 48000, 64000, 80000, 96000]),  # the confirmation protocol
        (False, [16000, 32000, 48000, 64000, 80000, 96000]),
    ],
)
def test_the_plan_matches_the_runners_schedule(at_start, want):
    cfg = SimpleNamespace(eval_at_start=at_start, eval_every=16000, total_env_steps=96000)
    assert planned_steps()(cfg) == want


def test_the_plan_matches_a_finished_runs_evaluations():
    import csv

    run = ROOT / "docs" / "campaign" / "can-confirm" / "pss-s10"
    if not (run / "evals.csv").exists():
        pytest.skip("the committed can-confirm run is absent")
    from pss.learning.run_folder import load_run_config

    with open(run / "evals.csv") as f:
        done = [int(r["env_steps"]) for r in csv.DictReader(f)]
    assert planned_steps()(load_run_config(run)) == done
