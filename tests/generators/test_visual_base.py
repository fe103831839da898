"""The visual generator family (pss.generators.vision): an image encoder and a few state entries
condition the DDIM / Euler decoders; `pss pretrain --camera` trains it on images.npz; the probe
and the env options carry its frames. Synthetic data: no simulator, no GL."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pss.data.npz import DatasetError, Trajectories, load_dataset, save_npz
from pss.errors import PSSError
from pss.generators import load_generator, save_generator
from pss.generators.base import GeneratorInputError, bind_observation_spec, camera_options
from pss.generators.checkpoint import make_generator
from pss.generators.config import BackboneConfig, GeneratorConfig, SamplerConfig, VisionConfig
from pss.generators.pretrain import PretrainConfig, pretrain
from pss.generators.vision import SpatialSoftmax
from pss.observation import ObservationSpec
from pss.steering.probe import response_matrices
from pss.utils.common import save_npz as save_arrays

CAM = "cam"
FEATURE = f"image.{CAM}"
SIZE = 16


def visual_config(family="diffusion", indices=(0, 2), size=SIZE) -> GeneratorConfig:
    return GeneratorConfig(
        family,
        BackboneConfig(obs_dim=5, horizon=2, action_dim=2, mlp_dims=(32, 32, 32)),
        SamplerConfig(denoising_steps=10, ddim_steps=4, flow_steps=4),
        VisionConfig(
            camera=CAM, image_size=size, channels=(8, 8), strides=(2, 2), groups=4,
            keypoints=4, features=6, state_indices=indices,
        ),
    )  # fmt: skip


def observation(n=3, seed=0, size=SIZE):
    rng = np.random.default_rng(seed)
    return {
        "state": rng.standard_normal((n, 5)).astype(np.float32),
        FEATURE: rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
    }


@pytest.mark.parametrize("family", ["diffusion", "flow"])
def test_the_decode_reads_the_frame_and_only_the_chosen_state_entries(family):
    gen = make_generator(visual_config(family))
    assert gen.reads_images
    assert gen.observation_spec == ObservationSpec.state(5).with_camera(CAM, SIZE)
    obs, w = observation(), torch.randn(3, 4)
    out = gen.decode(obs, w)
    assert out.shape == (3, 2, 2) and torch.equal(out, gen.decode(obs, w))
    other_frame = {**obs, FEATURE: observation(seed=1)[FEATURE]}
    assert not torch.allclose(gen.decode(other_frame, w), out)
    for entry in (0, 2):  # each entry the base reads, alone
        read = {**obs, "state": obs["state"].copy()}
        read["state"][:, entry] += 1.0
        assert not torch.allclose(gen.decode(read, w), out), entry
    unread = {**obs, "state": obs["state"].copy()}
    unread["state"][:, [1, 3, 4]] += 1.0  # entries it does not read (an object's state)
    assert torch.equal(gen.decode(unread, w), out)
    # features it does not read (a camera SAC observes) are left aside
    assert torch.equal(gen.decode({**obs, "image.other": obs[FEATURE]}, w), out)


@pytest.mark.parametrize("family", ["diffusion", "flow"])
def test_the_image_is_encoded_once_per_decode_not_once_per_step(monkeypatch, family):
    gen = make_generator(visual_config(family))
    calls = []
    encoder = gen.network.encoder
    real = type(encoder).forward
    monkeypatch.setattr(type(encoder), "forward", lambda self, x: calls.append(1) or real(self, x))
    gen.decode(observation(), torch.randn(3, 4))
    assert len(calls) == 1 and gen.nfe == 4


def test_spatial_softmax_returns_the_expected_pixel_coordinates():
    pool = SpatialSoftmax(1, 5, 7, 1)
    with torch.no_grad():
        pool.keypoints.weight.fill_(1.0)
        pool.keypoints.bias.zero_()
    x = torch.full((1, 1, 5, 7), -50.0)
    x[0, 0, 4, 1] = 50.0  # row 4 of 5 (y = +1), column 1 of 7 (x = -2/3)
    assert pool(x).tolist()[0] == pytest.approx([-2 / 3, 1.0], abs=1e-5)
    x = torch.zeros((1, 1, 5, 7))  # flat: the centre
    assert pool(x).tolist()[0] == pytest.approx([0.0, 0.0], abs=1e-6)


def test_bad_inputs_name_the_feature_and_the_expected_form():
    gen = make_generator(visual_config())
    obs, w = observation(), torch.randn(3, 4)
    with pytest.raises(GeneratorInputError, match=r"dict of the features state, image.cam"):
        gen.decode(obs["state"], w)
    with pytest.raises(GeneratorInputError, match=r"'image.cam' must have shape \[B, 16, 16, 3\]"):
        gen.decode({**obs, FEATURE: obs[FEATURE][:, :8]}, w)
    with pytest.raises(GeneratorInputError, match=r"'image.cam' must be uint8"):
        gen.decode({**obs, FEATURE: obs[FEATURE].astype(np.float32)}, w)
    with pytest.raises(GeneratorInputError, match=r"missing image.cam"):
        gen.decode({"state": obs["state"]}, w)
    with pytest.raises(GeneratorInputError, match=r"'noise' must have shape \[3, 4\]"):
        gen.decode(obs, torch.randn(2, 4))
    with pytest.raises(PSSError, match=r"'vision.strides' needs one stride per entry"):
        cfg = visual_config()
        make_generator(
            GeneratorConfig(cfg.family, cfg.backbone, cfg.sampler,
                            VisionConfig(camera=CAM, image_size=SIZE, channels=(8,), strides=(2, 2)))
        )  # fmt: skip


def test_a_visual_checkpoint_round_trips_exactly(tmp_path):
    from pss.data.normalization import Normalization

    gen = make_generator(visual_config("flow"))
    gen.normalization = Normalization.from_data(np.random.randn(20, 5), np.random.randn(20, 2))
    save_generator(gen, tmp_path / "v.pt")
    back = load_generator(tmp_path / "v.pt")
    assert back.config == gen.config and back.config.vision.state_indices == (0, 2)
    assert back.normalization.digest() == gen.normalization.digest()
    obs, w = observation(), torch.randn(3, 4)
    assert torch.equal(back.decode(obs, w), gen.decode(obs, w))
    assert back.describe()["observation_spec"] == "state float32[5], image.cam uint8[16, 16, 3]"


def test_probe_responses_of_a_visual_base_match_decodes_one_state_at_a_time():
    torch.manual_seed(0)
    gen = make_generator(visual_config())
    obs, w = observation(n=2), torch.randn(2, 4, generator=torch.Generator().manual_seed(0))
    R = response_matrices(gen, obs, w, delta=0.1, max_batch=3)  # batches cut across states
    assert R.shape == (2, 4, 4)
    for j in range(2):
        one = {k: v[j : j + 1] for k, v in obs.items()}
        base = gen.decode(one, w[j : j + 1]).double().reshape(-1)
        for i in range(4):
            moved = w[j : j + 1].clone()
            moved[0, i] += 0.1
            want = (gen.decode(one, moved).double().reshape(-1) - base) / 0.1
            # float32 decodes of 1 and of 3 rows may round apart: 1e-6 / delta at most
            assert torch.allclose(R[j, i], want, atol=1e-4), (R[j, i], want)


def test_sac_reads_the_frozen_encoder_s_features_of_each_frame_in_place_of_it():
    from pss.learning.base_features import add_base_features, with_base_features

    gen = make_generator(visual_config())
    spec = with_base_features(gen.observation_spec, gen)
    assert list(spec) == ["state", "features.cam"] and spec["features.cam"].shape == (6,)
    obs = observation(n=4, seed=2)
    seen = add_base_features(spec, gen, obs)
    assert set(seen) == {"state", "features.cam"}
    assert np.array_equal(seen["state"], obs["state"])
    with torch.no_grad():
        want = gen.network.encoder(torch.from_numpy(obs[FEATURE]))
    np.testing.assert_array_equal(seen["features.cam"], want.numpy())
    assert seen["features.cam"].std(0).max() > 1e-6  # each row its own frame's features
    assert add_base_features(gen.observation_spec, gen, obs) is obs  # nothing to add: unchanged
    state_gen = make_generator(GeneratorConfig(backbone=BackboneConfig(obs_dim=5, action_dim=2)))
    with pytest.raises(PSSError, match=r"field 'sac_image_encoder': 'base' borrows"):
        with_base_features(ObservationSpec.state(5).with_camera(CAM, SIZE), state_gen)


def test_the_env_renders_the_camera_the_base_reads():
    gen = make_generator(visual_config())
    assert camera_options(gen) == {"camera": CAM, "image_size": SIZE}
    assert camera_options(gen, {"camera": CAM, "image_size": SIZE}) == {
        "camera": CAM,
        "image_size": SIZE,
    }
    for asked in (
        {"camera": "other", "image_size": SIZE},
        {"camera": CAM, "image_size": 64},
        {"camera": CAM},
    ):  # another camera, or its own at another size (64: the default)
        with pytest.raises(PSSError, match=r"field 'camera': the base reads image.cam at 16x16"):
            camera_options(gen, asked)  # fmt: skip
    state_gen = make_generator(GeneratorConfig(backbone=BackboneConfig(obs_dim=5, action_dim=2)))
    assert camera_options(state_gen, {"camera": "x", "image_size": 8}) == {
        "camera": "x",
        "image_size": 8,
    }


def test_a_visual_base_binds_a_tasks_named_features_and_keeps_its_frame():
    gen = make_generator(visual_config())
    bind_observation_spec(gen, ObservationSpec.vectors(robot=3, goal=2))
    assert list(gen.observation_spec) == ["robot", "goal", FEATURE]
    obs = observation()
    named = {"robot": obs["state"][:, :3], "goal": obs["state"][:, 3:], FEATURE: obs[FEATURE]}
    fresh = make_generator(visual_config())
    fresh.network.load_state_dict(gen.network.state_dict())
    w = torch.randn(3, 4)
    assert torch.equal(gen.decode(named, w), fresh.decode(obs, w))
    with pytest.raises(PSSError, match="conditions on"):
        bind_observation_spec(make_generator(visual_config()), ObservationSpec.state(6))
    # a task spec with SAC's own camera: the base keeps its frame, not SAC's
    other = make_generator(visual_config())
    bind_observation_spec(other, ObservationSpec.state(5).with_camera("sac_cam", 32))
    assert list(other.observation_spec) == ["state", FEATURE]


# ------------------------------------------------------------------------------ pretraining
@pytest.fixture
def visual_dataset(tmp_path):
    """40 trajectories of 6 steps: the action is the bright pixel's column (in [-1, 1]), seen only
    in the frame, so a base that ignored the frame could not fit it."""
    rng = np.random.default_rng(0)
    n_traj, length = 40, 6
    n = n_traj * length
    images = np.zeros((n, SIZE, SIZE, 3), np.uint8)
    cols = rng.integers(0, SIZE, n_traj).repeat(length)
    images[np.arange(n), SIZE // 2, cols] = 255
    images[np.arange(n), SIZE // 2 + 1, cols] = 255
    x = cols / (SIZE - 1) * 2 - 1
    actions = np.stack([x, -x], 1).astype(np.float32) * 0.8
    states = rng.uniform(-1, 1, (n, 5)).astype(np.float32)
    d = tmp_path / "data"
    save_npz(
        d / "train.npz",
        Trajectories(states, actions, np.zeros(n, np.float32), np.zeros(n, bool),
                     np.full(n_traj, length)),
    )  # fmt: skip
    save_arrays(d / "images.npz", **{FEATURE: images})
    return d


def visual_pretrain(data, out, **kw):
    base = dict(
        data=data, out=out, arch="small", epochs=8, batch_size=32, val_every=2, save_every=2,
        snapshot_every=0, progress=False, device="cpu", warmup_steps=5, horizon=2,
        camera=CAM, state_indices=(0,), lr=3e-3, denoising_steps=10, ddim_steps=4,
    )  # fmt: skip
    base.update(kw)
    return PretrainConfig(**base)


def test_pretrain_with_a_camera_learns_from_the_frames(visual_dataset, tmp_path):
    # no random shift here: the label is the pixel's absolute column, which a shift would blur
    cfg = visual_pretrain(visual_dataset, tmp_path / "run", epochs=60, ema_decay=0.9, image_shift=0)
    best = pretrain(cfg)
    gen = load_generator(best)
    assert gen.reads_images and gen.config.vision.state_indices == (0,)
    assert gen.config.vision.image_size == SIZE
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["generator"]["vision"]["camera"] == CAM
    vals = [
        json.loads(line)["val_mse"]
        for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
        if '"val"' in line
    ]
    # the column is in the frame only: fitting it beats the best frame-blind answer (its mean)
    ds = load_dataset(visual_dataset, 0.1, 0, camera=CAM)
    blind = float(((ds.val.actions - ds.train.actions.mean(0)) ** 2).mean())
    assert min(vals) < 0.5 * blind, (vals, blind)


def test_a_killed_visual_pretraining_resumes_to_the_same_weights(
    visual_dataset, tmp_path, monkeypatch
):
    from pss.data import npz

    straight = tmp_path / "a"
    pretrain(visual_pretrain(visual_dataset, straight, epochs=4))
    real_get, calls = npz.WindowBatches.get, []

    def dying_get(self, idx):
        calls.append(1)
        if len(calls) == 6 * 3 + 1 + 2:  # in epoch 4 (6 batches an epoch, one validation)
            raise KeyboardInterrupt
        return real_get(self, idx)

    monkeypatch.setattr(npz.WindowBatches, "get", dying_get)
    with pytest.raises(KeyboardInterrupt):
        pretrain(visual_pretrain(visual_dataset, tmp_path / "b", epochs=4))
    monkeypatch.setattr(npz.WindowBatches, "get", real_get)
    assert torch.load(tmp_path / "b" / "state.pt", weights_only=True)["epoch"] == 2
    calls.clear()
    monkeypatch.setattr(
        npz.WindowBatches, "get", lambda self, idx: calls.append(1) or real_get(self, idx)
    )
    pretrain(visual_pretrain(visual_dataset, tmp_path / "b", epochs=4))  # the same command
    assert len(calls) == 6 * 2 + 1  # epochs 3 and 4 and one validation: it resumed, not restarted
    epochs = [
        json.loads(line)["epoch"]
        for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()
        if '"train"' in line
    ]
    assert epochs == [1, 2, 3, 4]
    a = torch.load(straight / "last.pt", weights_only=True)["ema"]
    b = torch.load(tmp_path / "b" / "last.pt", weights_only=True)["ema"]
    assert a.keys() == b.keys() and any(k.startswith("encoder.") for k in a)
    for k in a:  # the shifts and the noise are drawn again exactly
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=0)


def test_the_random_shift_augments_the_training_frames(visual_dataset, tmp_path, monkeypatch):
    import pss.generators.pretrain as module

    seen = []
    real = module.shift_images
    monkeypatch.setattr(
        module, "shift_images", lambda img, pad, g: seen.append(pad) or real(img, pad, g)
    )
    shifted = load_generator(pretrain(visual_pretrain(visual_dataset, tmp_path / "a", epochs=1)))
    plain = load_generator(
        pretrain(visual_pretrain(visual_dataset, tmp_path / "b", epochs=1, image_shift=0))
    )
    assert set(seen) == {4, 0} and len(seen) == 2 * 6  # every batch of both runs
    a, b = shifted.network.state_dict(), plain.network.state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)


def test_shift_images_moves_each_frame_by_its_own_drawn_offset():
    from pss.generators.vision import shift_images
    from pss.utils.nn import random_shift

    img = torch.randint(0, 256, (6, SIZE, SIZE, 3), dtype=torch.uint8)
    out = shift_images(img, 4, torch.Generator().manual_seed(5))
    shifts = torch.randint(0, 9, (6, 2), generator=torch.Generator().manual_seed(5))
    assert torch.equal(out, random_shift(img, 4, shifts))
    assert not torch.equal(out, img.float()) and (shifts != 4).any()
    assert torch.equal(shift_images(img, 0), img.float())


def test_window_batches_pair_each_window_with_the_frame_of_its_first_state():
    from pss.data.npz import WindowBatches, window_starts

    lengths = np.array([5, 7, 4])
    n = int(lengths.sum())
    images = np.zeros((n, SIZE, SIZE, 3), np.uint8)
    images[:, 0, 0, 0] = np.arange(n)  # each frame names its row
    states = np.arange(n, dtype=np.float32)[:, None].repeat(5, 1)
    traj = Trajectories(states, np.zeros((n, 2), np.float32), np.zeros(n, np.float32),
                        np.zeros(n, bool), lengths, images)  # fmt: skip
    wb = WindowBatches(traj, 3, "cpu", FEATURE)
    idx = torch.arange(len(wb))
    obs, _ = wb.get(idx)
    starts = window_starts(lengths, 3)
    assert obs[FEATURE][:, 0, 0, 0].tolist() == starts.tolist()
    assert obs["state"][:, 0].tolist() == starts.tolist()


def test_visual_data_errors_are_one_line(visual_dataset, tmp_path):
    (visual_dataset / "images.npz").rename(tmp_path / "images.npz")
    with pytest.raises(
        DatasetError, match=r"no images.npz; collect it with `pss demos --camera cam`"
    ):
        load_dataset(visual_dataset, camera=CAM)
    f = dict(np.load(tmp_path / "images.npz"))
    save_arrays(visual_dataset / "images.npz", **{FEATURE: f[FEATURE][:-1]})
    with pytest.raises(DatasetError, match=r"has 239 frames but train.npz has 240 states"):
        load_dataset(visual_dataset, camera=CAM)
    with pytest.raises(DatasetError, match=r"lacks 'image.other'"):
        load_dataset(visual_dataset, camera="other")
    with pytest.raises(PSSError, match=r"field 'state_indices' must be distinct entries of the 5"):
        save_arrays(visual_dataset / "images.npz", **{FEATURE: f[FEATURE]})
        pretrain(visual_pretrain(visual_dataset, tmp_path / "bad", state_indices=(0, 7)))
    assert not (tmp_path / "bad").exists()  # the refusal wrote nothing
    before = load_dataset(visual_dataset, camera=CAM).content_hash
    f2 = f[FEATURE].copy()
    f2[0, 0, 0, 0] ^= 1
    save_arrays(visual_dataset / "images.npz", **{FEATURE: f2})
    assert load_dataset(visual_dataset, camera=CAM).content_hash != before  # frames are hashed
    import shutil

    shutil.copy(visual_dataset / "train.npz", visual_dataset / "val.npz")
    with pytest.raises(DatasetError, match=r"images.npz holds train.npz's frames only"):
        load_dataset(visual_dataset, camera=CAM)


def test_the_split_keeps_each_frame_with_its_state(visual_dataset):
    ds = load_dataset(visual_dataset, 0.25, 3, camera=CAM)
    raw = np.load(visual_dataset / "images.npz")[FEATURE]
    states = ds.normalization.normalize_obs(np.load(visual_dataset / "train.npz")["states"])
    for part in (ds.train, ds.val):
        for s, img in zip(part.states[::7], part.images[::7], strict=True):
            row = int(np.flatnonzero(np.all(np.isclose(states, s), 1))[0])
            assert np.array_equal(raw[row], img)
