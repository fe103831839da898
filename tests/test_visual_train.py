"""A tiny pixel-SAC training on Fetch (``pss train … --camera``): the workers render real frames,
the replay stores them, the run resumes, and ``pss eval`` scores its pixel actor. Skips where no
offscreen GL backend exists."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from tests.tiny_runs import TINY_TRAIN, evals_without_wall

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")
CAM = "external_camera_0"
FEATURE = f"image.{CAM}"


def _train(run, total: int) -> subprocess.CompletedProcess:
    args = [a for a in TINY_TRAIN]
    args[args.index("--total-env-steps") + 1] = str(total)
    return subprocess.run(
        [sys.executable, "-m", "pss.cli", "train", "diffusion-fetch-pick-place-pss",
         "--camera", CAM, "--image-size", "24", *args, "--run-dir", str(run)],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip


@pytest.fixture(scope="module")
def visual_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("visual") / "run"
    out = _train(run, 320)
    if out.returncode != 0 and "MUJOCO_GL" in out.stderr:
        pytest.skip(f"no offscreen rendering here: {out.stderr.strip().splitlines()[-1]}")
    assert out.returncode == 0, out.stderr[-3000:]
    return run


def test_a_camera_run_stores_rendered_frames_and_a_pixel_actor(visual_run):
    from pss.utils.common import load_npz

    cfg = json.loads((visual_run / "config.json").read_text())["train"]
    assert (cfg["camera"], cfg["image_size"]) == (CAM, 24)
    replay = sorted((visual_run / "checkpoints").glob("replay-*.npz"))[-1]
    f = load_npz(replay, "replay")
    frames = f[f"frames.{FEATURE}"]
    n = int(f["size"])
    assert frames.dtype == np.uint8 and frames.shape[1:] == (24, 24, 3)
    assert frames.std() > 5  # rendered scenes, not blanks
    assert n <= len(frames) < 1.5 * n  # about one frame per transition, not two
    ck = torch.load(visual_run / "checkpoints" / "latest.pt", weights_only=True)
    spec = ck["sac"]["observation_spec"]
    assert spec[FEATURE] == {"shape": [24, 24, 3], "dtype": "uint8", "kind": "image"}
    assert any(k.startswith("encoder.images.") for k in ck["sac"]["actor"])
    rows = evals_without_wall(visual_run)
    assert [r[0] for r in rows[1:]][-1] == "320"


def _replay_counts(run) -> tuple[int, int]:
    import numpy as np

    f = np.load(sorted((run / "checkpoints").glob("replay-*.npz"))[-1])
    return int(f["size"]), int(f[f"frame_count.{FEATURE}"])


def test_a_camera_run_resumes_and_its_actor_is_evaluated_with_the_camera(visual_run):
    size, count = _replay_counts(visual_run)
    out = _train(visual_run, 480)
    assert out.returncode == 0, out.stderr[-3000:]
    size2, count2 = _replay_counts(visual_run)
    # the resumed replay kept its transitions and frames, and went on adding to them
    assert size2 > size and count2 > count and count2 - count <= 1.25 * (size2 - size) + 4
    assert int(evals_without_wall(visual_run)[-1][0]) >= 480  # whole chunks: 484
    ev = subprocess.run(
        [sys.executable, "-m", "pss.cli", "eval", str(visual_run), "--episodes", "2",
         "--n-envs", "2", "--json"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert ev.returncode == 0, ev.stderr[-3000:]
    res = json.loads(ev.stdout)
    assert res["episodes"] == 2 and 0.0 <= res["success_rate"] <= 1.0
