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


def _session(run, preset: str, *extra: str) -> int:
    """A 2-episode session on the simulated Fetch robot at 300 ms latency (virtual clock)."""
    return main(
        ["robot", "train", "--sim", "fetch-pick-place", "--preset", preset, *extra,
         "--virtual-clock", "--episodes", "2", "--warmup-blocks", "1", "--hidden", "16", "16",
         "--latency-s", "0.3", "--run-dir", str(run), "--no-progress"]
    )  # fmt: skip


def _deploy(run) -> int:
    return main(
        ["robot", "deploy", str(run), "--sim", "fetch-pick-place", "--episodes", "1",
         "--virtual-clock", "--no-progress"]
    )  # fmt: skip


def test_a_camera_session_learns_from_rendered_frames_and_deploys_with_them(tmp_path, capsys):
    run = tmp_path / "session"
    rc = _session(run, "diffusion-fetch-pick-place-camera-pss")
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
    rc = _deploy(run)
    assert rc == 0, capsys.readouterr().err
    assert json.loads((run / "deploy" / "deploy.json").read_text())["episodes"] == 1


def _tiny_visual_base(path, size: int = 16):
    """An untrained visual base for Fetch (the shipped state base's statistics, the task's
    proprioception, a 16-pixel frame of external_camera_0), saved to ``path``."""
    from pss.generators import load_generator, save_generator
    from pss.generators.checkpoint import make_generator
    from pss.generators.config import BackboneConfig, GeneratorConfig, VisionConfig
    from pss.generators.zoo import builtin_checkpoint
    from pss.tasks import task_spec

    state = load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))
    cfg = GeneratorConfig(
        "diffusion",
        BackboneConfig(obs_dim=28, horizon=4, action_dim=4, mlp_dims=(32, 32, 32)),
        vision=VisionConfig(
            camera="external_camera_0", image_size=size, channels=(8, 8), strides=(2, 2),
            groups=4, keypoints=4, features=8,
            state_indices=task_spec("fetch-pick-place").proprioception,
        ),
    )  # fmt: skip
    with torch.random.fork_rng():
        torch.manual_seed(0)
        gen = make_generator(cfg, normalization=state.normalization)
    gen.metadata.update(task="fetch-pick-place")
    save_generator(gen, path)
    return path


def test_a_session_steers_a_visual_base_on_its_features_and_deploys_it(tmp_path, capsys):
    ck = _tiny_visual_base(tmp_path / "visual.pt")
    run = tmp_path / "visual-session"
    rc = _session(
        run, "diffusion-fetch-pick-place-visual-pss", "--checkpoint", str(ck),
        "--waypoints-per-block", "4",
    )  # fmt: skip
    err = capsys.readouterr().err
    if rc != 0 and "MUJOCO_GL" in err:
        pytest.skip(f"no offscreen rendering here: {err.strip()}")
    assert rc == 0, err
    ck_state = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    # SAC observed the state and the base's features of the rendered frames, not the frames
    assert list(ck_state["sac"]["observation_spec"]) == ["state", "features.external_camera_0"]
    f = np.load(sorted((run / "checkpoints").glob("replay-*.npz"))[-1])
    assert not any(k.startswith("frames.") for k in f.files)
    feats = f["obs.features.external_camera_0"][: int(f["size"])]
    assert feats.shape[1] == 8 and feats.std(0).max() > 1e-6  # each block its own frame
    rc = _deploy(run)
    assert rc == 0, capsys.readouterr().err
    assert json.loads((run / "deploy" / "deploy.json").read_text())["episodes"] == 1
