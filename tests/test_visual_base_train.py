"""A visual base from end to end on Fetch, through the command line: `pss demos --camera` renders
the frames, `pss pretrain --camera` trains a base on them, `pss probe` probes it on rendered
rollouts, and `pss train` steers it with SAC on the base's frozen image features (the replay
holds features, not frames) or with SAC's own pixel encoder. Skips where no offscreen GL
backend exists."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from tests.tiny_runs import TINY_TRAIN

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")
CAM = "external_camera_0"
SIZE = 16


def _pss(*args: str, timeout: int = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pss.cli", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def visual_base(tmp_path_factory):
    root = tmp_path_factory.mktemp("visual_base")
    out = _pss("demos", "--task", "fetch-pick-place", "--out", str(root / "data"),
               "--episodes", "6", "--camera", CAM, "--image-size", str(SIZE), "--no-progress")  # fmt: skip
    if out.returncode != 0 and "MUJOCO_GL" in out.stderr:
        pytest.skip(f"no offscreen rendering here: {out.stderr.strip().splitlines()[-1]}")
    assert out.returncode == 0, out.stderr[-3000:]
    out = _pss("pretrain", "--data", str(root / "data"), "--out", str(root / "base"),
               "--camera", CAM, "--task", "fetch-pick-place", "--arch", "small", "--epochs", "2",
               "--batch-size", "32", "--val-every", "1", "--device", "cpu", "--no-progress")  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return root


def test_the_base_trained_on_rendered_frames_reads_them_and_the_proprioception(visual_base):
    from pss.generators import load_generator
    from pss.tasks import task_spec

    gen = load_generator(visual_base / "base" / "best.pt")
    assert gen.reads_images and gen.config.vision.feature == f"image.{CAM}"
    assert gen.config.vision.state_indices == task_spec("fetch-pick-place").proprioception
    assert gen.observation_spec[f"image.{CAM}"].shape == (SIZE, SIZE, 3)
    frames = np.load(visual_base / "data" / "images.npz")[f"image.{CAM}"]
    assert frames.std() > 5  # rendered scenes, not blanks


def test_the_probe_s_rollouts_keep_the_rendered_frames_of_their_states(visual_base):
    from pss.generators import load_generator
    from pss.steering.measure import probe_states

    gen = load_generator(visual_base / "base" / "best.pt")
    states = probe_states(gen, "fetch-pick-place", 8, seed=0, n_envs=2)
    frames = states[f"image.{CAM}"]
    assert set(states) == {"state", f"image.{CAM}"} and frames.shape == (8, SIZE, SIZE, 3)
    assert frames.std() > 5 and len({f.tobytes() for f in frames}) >= 2


def test_the_probe_renders_the_frames_the_base_reads(visual_base):
    out = _pss("probe", "--checkpoint", str(visual_base / "base" / "best.pt"), "--task",
               "fetch-pick-place", "--n", "8", "--n-envs", "2", "--out",
               str(visual_base / "probe"), "--no-progress", "--json")  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    spec = json.loads((visual_base / "probe" / "spectrum.json").read_text())
    assert spec["N"] == 8 and spec["D"] == 16 and len(spec["eigenvalues"]) == 16
    assert spec["eigenvalues"][0] > 0


def _train(visual_base, name: str, *extra: str) -> tuple[subprocess.CompletedProcess, object]:
    run = visual_base / name
    out = _pss("train", "diffusion-fetch-pick-place-visual-pss", "--checkpoint",
               str(visual_base / "base" / "best.pt"), *TINY_TRAIN, *extra, "--run-dir", str(run))  # fmt: skip
    return out, run


def test_sac_on_the_base_features_stores_features_not_frames(visual_base):
    out, run = _train(visual_base, "features")
    assert out.returncode == 0, out.stderr[-3000:]
    cfg = json.loads((run / "config.json").read_text())["train"]
    assert cfg["sac_image_encoder"] == "base" and cfg["visual_base"] is True
    ck = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    spec = ck["sac"]["observation_spec"]
    assert spec[f"features.{CAM}"] == {"shape": [64], "dtype": "float32", "kind": "vector"}
    assert f"image.{CAM}" not in spec
    assert not any(k.startswith("encoder.images.") for k in ck["sac"]["actor"])
    replay = np.load(sorted((run / "checkpoints").glob("replay-*.npz"))[-1])
    assert not any(k.startswith("frames.") for k in replay.files)
    # the stored features are a function of the rendered frames: they vary from row to row,
    # and a next observation's features are the following observation's (the same frame)
    n = int(replay["size"])
    obs = replay[f"obs.features.{CAM}"][:n]
    nxt = replay[f"next_obs.features.{CAM}"][:n]
    assert obs.shape[1] == 64 and obs.std(0).max() > 1e-4
    rows = {r.tobytes() for r in obs}
    assert np.mean([r.tobytes() in rows for r in nxt]) > 0.5
    ev = _pss("eval", str(run), "--episodes", "2", "--n-envs", "2", "--json")
    assert ev.returncode == 0, ev.stderr[-3000:]
    assert json.loads(ev.stdout)["episodes"] == 2


def test_pixel_sac_on_a_visual_base_stores_the_frames(visual_base):
    out, run = _train(visual_base, "pixels", "--sac-image-encoder", "sac")
    assert out.returncode == 0, out.stderr[-3000:]
    replay = np.load(sorted((run / "checkpoints").glob("replay-*.npz"))[-1])
    frames = replay[f"frames.image.{CAM}"]
    assert frames.dtype == np.uint8 and frames.shape[1:] == (SIZE, SIZE, 3)


def test_a_second_camera_beside_the_base_s_is_one_line(visual_base):
    out, _ = _train(visual_base, "two", "--camera", "head_camera_rgb")
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert "field 'camera': the base reads image.external_camera_0 at 16x16" in last, last
