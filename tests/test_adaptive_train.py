"""The three state-adaptive variants through ``pss train`` and ``pss eval`` on Fetch
(docs/adaptive.md): each trains, resumes to exactly the run it would have been unbroken, and
deploys its actor with the basis it learned with."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pss.cli import main
from tests.tiny_runs import TINY_TRAIN, evals_without_wall

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

ADAPT = ["--adapt-every", "100", "--adapt-states", "32", "--adapt-clusters", "3"]


def _train(run, adapt: str, total: int) -> None:
    args = list(TINY_TRAIN)
    args[args.index("--total-env-steps") + 1] = str(total)
    assert main(["train", "diffusion-fetch-pick-place-pss", "--adapt", adapt, *ADAPT, *args,
                 "--run-dir", str(run)]) == 0  # fmt: skip


def _lines(run, event):
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r["event"] == event]


@pytest.mark.slow
@pytest.mark.parametrize("adapt", ["cluster", "local", "reprobe"])
def test_an_adaptive_run_resumes_to_the_unbroken_run_and_deploys(tmp_path, adapt):
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    _train(whole, adapt, 320)
    _train(parts, adapt, 160)
    _train(parts, adapt, 320)  # the budget extended: resumed from the checkpoint at 164
    assert evals_without_wall(parts) == evals_without_wall(whole)
    a, b = (torch.load(r / "checkpoints" / "latest.pt", weights_only=True) for r in (whole, parts))
    for key, value in a["sac"]["actor"].items():
        torch.testing.assert_close(b["sac"]["actor"][key], value, rtol=0, atol=0)
    cfg = json.loads((whole / "config.json").read_text())["train"]
    assert cfg["adapt"] == adapt
    if adapt == "cluster":
        f = np.load(whole / "clusters.npz")
        assert f["bases"].shape[1:] == (16, 8) and 1 <= len(f["centroids"]) <= 3
        assert f["counts"].sum() == 32  # the adapt_states probe states
    if adapt == "reprobe":
        # due at 100 env steps past the warm-up, then every 100: the basis of the checkpoint is
        # the last re-probe's, on both runs alike
        steps = [r["env_steps"] for r in _lines(whole, "reprobe")]
        assert steps == [r["env_steps"] for r in _lines(parts, "reprobe")]
        assert len(steps) == 3 and all(b - a >= 100 for a, b in zip(steps, steps[1:], strict=False))
        V0 = np.load(whole / "basis.npz")["V"]
        torch.testing.assert_close(b["adapt"]["V"], a["adapt"]["V"], rtol=0, atol=0)
        assert not np.allclose(a["adapt"]["V"].numpy()[:, :8], V0[:, :8])  # it moved
        assert a["adapt"]["count"] == 3
        # a deployed actor steers along the basis it learned with, latest and best alike
        from pss.learning.build import load_actor

        ta = load_actor(whole, torch.device("cpu"))
        np.testing.assert_array_equal(ta.latent.basis.V, a["adapt"]["V"].numpy())
        best = torch.load(whole / "checkpoints" / "best_actor.pt", weights_only=True)
        tb = load_actor(whole, torch.device("cpu"), best=True)
        np.testing.assert_array_equal(tb.latent.basis.V, best["adapt"]["V"].numpy())
    else:
        assert a["adapt"] is None and not _lines(whole, "reprobe")
        from pss.learning.build import load_actor

        ta = load_actor(whole, torch.device("cpu"))
        assert ta.latent.follows_state  # deployed with its per-decode basis
    assert main(["eval", str(whole), "--episodes", "2", "--n-envs", "2", "--no-progress"]) == 0
