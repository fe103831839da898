"""A robot session whose learner observes the simulated robot's camera (pixel SAC on the
state base, 300 ms latency on the virtual clock), then its deployment with the same camera."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pss.cli import main

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")
FEATURE = "image.external_camera_0"


def test_a_camera_session_learns_from_rendered_frames_and_deploys_with_them(tmp_path, capsys):
    run = tmp_path / "session"
    rc = main(
        ["robot", "train", "--sim", "fetch-pick-place", "--preset",
         "diffusion-fetch-pick-place-camera-pss", "--virtual-clock", "--episodes", "2",
         "--warmup-blocks", "1", "--hidden", "16", "16", "--latency-s", "0.3",
         "--run-dir", str(run), "--no-progress"]
    )  # fmt: skip
    err = capsys.readouterr().err
    if rc != 0 and "MUJOCO_GL" in err:
        pytest.skip(f"no offscreen rendering here: {err.strip()}")
    assert rc == 0, err
    cfg = json.loads((run / "config.json").read_text())["train"]
    assert cfg["camera"] == "external_camera_0" and cfg["image_size"] == 64
    ck = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert list(ck["sac"]["observation_spec"]) == ["state", FEATURE]
    replay = sorted((run / "checkpoints").glob("replay-*.npz"))[-1]
    f = np.load(replay)
    n, frames = int(f["size"]), f[f"frames.{FEATURE}"]
    assert n >= 2 and frames.shape[1:] == (64, 64, 3) and frames.std() > 5
    # one block is one transition: the blocks of an episode share their frames
    assert n < len(frames) <= n + 2 * 2
    rc = main(
        ["robot", "deploy", str(run), "--sim", "fetch-pick-place", "--episodes", "1",
         "--virtual-clock", "--no-progress"]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    assert json.loads((run / "deploy" / "deploy.json").read_text())["episodes"] == 1
