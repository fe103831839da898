"""A run folder written by PSS before observation specs (at 6f659c8: flat SAC checkpoints
without a recorded spec, replay members ``obs`` / ``next_obs``) keeps working: it resumes to the
same numbers a fresh run of the longer budget gives, and its actor loads for evaluation.

``tests/fixtures/run_before_specs`` is that run (``pss train diffusion-fetch-pick-place-pss
--task fetch-pick-place --total-env-steps 320 --eval-every 160 --eval-episodes 4 --n-envs 2
--eval-n-envs 2 --warmup-steps 5 --updates-per-vector-step 1 --probe-n 8 --sac.hidden 16 16
--sac.batch-size 16 --replay-capacity 5000``), its figures and TensorBoard files left out."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from pss.cli import main
from tests.tiny_runs import evals_without_wall

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

OLD = Path(__file__).parent / "fixtures" / "run_before_specs"
ARGS = [
    "diffusion-fetch-pick-place-pss", "--task", "fetch-pick-place", "--eval-every", "160",
    "--eval-episodes", "4", "--n-envs", "2", "--eval-n-envs", "2", "--warmup-steps", "5",
    "--updates-per-vector-step", "1", "--probe-n", "8", "--sac.hidden", "16", "16",
    "--sac.batch-size", "16", "--replay-capacity", "5000", "--no-progress", "--device", "cpu",
]  # fmt: skip


def test_a_run_from_before_specs_resumes_to_the_fresh_runs_numbers(tmp_path):
    old = tmp_path / "old"
    shutil.copytree(OLD, old)
    before = evals_without_wall(old)
    assert main(["train", *ARGS, "--run-dir", str(old), "--total-env-steps", "480"]) == 0
    fresh = tmp_path / "fresh"
    assert main(["train", *ARGS, "--run-dir", str(fresh), "--total-env-steps", "480"]) == 0
    resumed = evals_without_wall(old)
    assert resumed[: len(before)] == before  # the old rows are kept as they were
    assert len(resumed) == len(before) + 1 and resumed == evals_without_wall(fresh)


def test_the_actor_of_a_run_from_before_specs_loads_for_evaluation(tmp_path, capsys):
    old = tmp_path / "old"
    shutil.copytree(OLD, old)
    import torch

    from pss.learning.build import load_actor

    for best in ("--best", "--no-best"):  # best_actor.pt and latest.pt
        assert main(["eval", str(old), best, "--episodes", "2", "--n-envs", "2", "--json",
                     "--no-progress"]) == 0  # fmt: skip
        assert '"success_rate"' in capsys.readouterr().out
    # each loads the weights its old file holds (the best evaluation was the last one here,
    # so the two hold the same actor: what is checked is that each old file is read)
    files = {
        True: torch.load(old / "checkpoints" / "best_actor.pt", weights_only=True)["actor"],
        False: torch.load(old / "checkpoints" / "latest.pt", weights_only=True)["sac"]["actor"],
    }
    for best, want in files.items():
        actor = load_actor(old, torch.device("cpu"), best=best).actor
        got = actor.state_dict()
        assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)
