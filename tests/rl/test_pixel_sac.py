"""Pixel SAC (pss.rl.encoders, pss.rl.sac): an image encoder trained by the critics' loss and
read detached by the actor, DrQ-v2's random shift, and a run that must read the image to earn
its reward."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.observation import Feature, ObservationSpec
from pss.rl.encoders import ImageEncoderConfig, ObservationEncoder, random_shift
from pss.rl.replay import ReplayBuffer
from pss.rl.sac import SAC, SACConfig, make_actor

SPEC = ObservationSpec(
    {"image.cam": Feature((16, 16, 3), "uint8", "image"), "state": Feature((2,))}
)
CFG = SACConfig(
    hidden=(32, 32),
    batch_size=32,
    init_temperature=0.05,
    target_entropy=None,
    image=ImageEncoderConfig(channels=8, strides=(2, 2), features=16, shift_pad=2),
)


def _obs(rng, n: int, white: np.ndarray | None = None):
    """``n`` observations: a black or a white frame (``white``), and a state that says nothing."""
    white = rng.integers(0, 2, n).astype(bool) if white is None else white
    img = np.where(white[:, None, None, None], 230, 20).astype(np.uint8)
    img = np.broadcast_to(img, (n, 16, 16, 3)).copy()
    img[:, :2] = rng.integers(0, 256, (n, 2, 16, 3), dtype=np.uint8)  # a noisy band, for shifts
    return {"image.cam": img, "state": rng.normal(size=(n, 2)).astype(np.float32)}, white


def _change(now, before) -> float:
    return max(float((p - q).abs().max()) for p, q in zip(list(now), list(before), strict=True))


def test_random_shift_is_a_replicate_padded_crop_at_the_given_offsets():
    rng = np.random.default_rng(0)
    img = torch.as_tensor(rng.integers(0, 256, (3, 6, 5, 3), dtype=np.uint8))
    pad = 2
    shifts = torch.tensor([[0, 0], [2, 2], [4, 1]])  # (x, y)
    out = random_shift(img, pad, shifts)
    assert out.dtype == torch.float32 and out.shape == img.shape
    padded = np.pad(img.numpy(), ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    for i, (x, y) in enumerate(shifts.tolist()):
        np.testing.assert_array_equal(out[i].numpy(), padded[i, y : y + 6, x : x + 5])
    np.testing.assert_array_equal(out[1].numpy(), img[1].numpy())  # the centre is no shift


def test_the_critic_trains_the_image_encoder_and_the_actor_never_moves_it():
    sac = SAC(SPEC, 1, 1.0, CFG, seed=0)
    assert sac.actor.encoder.images is sac.critic.encoder.images  # one set of modules
    enc_params = {id(p) for p in sac.encoder.parameters()}
    assert enc_params and enc_params <= {id(p) for p in sac._critic_params}
    actor_opt = {id(p) for g in sac.actor_opt.param_groups for p in g["params"]}
    assert not enc_params & actor_opt
    assert not enc_params & {id(p) for p in sac.critic_target.parameters()}
    # the target critic has no encoder of its own: it reads the online encoder's features
    from pss.rl.encoders import ConvEncoder

    assert not any(isinstance(m, ConvEncoder) for m in sac.critic_target.modules())
    assert sum(p.numel() for p in sac.critic_target.parameters()) == sum(
        p.numel() for p in sac.critic.net.parameters()
    )
    # the actor's output does not reach the encoder's weights: its backward stops at the features
    o, _ = _obs(np.random.default_rng(0), 4)
    a, _ = sac.actor.sample({k: torch.as_tensor(v) for k, v in o.items()})
    grads = torch.autograd.grad(a.sum(), list(sac.encoder.parameters()), allow_unused=True)
    assert all(g is None for g in grads)
    rng = np.random.default_rng(1)
    rb = ReplayBuffer(256, SPEC, 1)
    o, _ = _obs(rng, 64)
    o2, _ = _obs(rng, 64)
    rb.add(o, rng.uniform(-1, 1, (64, 1)), rng.normal(size=64), o2, np.ones(64))
    before = [p.detach().clone() for p in sac.encoder.parameters()]
    # an actor learning rate a million times the critic's moves the encoder not at all beyond
    # what the critic's own tiny step does
    slow = SAC(SPEC, 1, 1.0, dataclasses.replace(CFG, critic_lr=1e-12, actor_lr=1e-1), seed=0)
    slow_before = [p.detach().clone() for p in slow.encoder.parameters()]
    g = torch.Generator().manual_seed(0)
    sac.update(rb.sample(5, 32, g))
    slow.update(rb.sample(5, 32, torch.Generator().manual_seed(0)))
    assert _change(sac.encoder.parameters(), before) > 1e-4
    assert _change(slow.encoder.parameters(), slow_before) < 1e-8
    fresh = SAC(SPEC, 1, 1.0, CFG, seed=0).actor.trunk.parameters()
    assert _change(slow.actor.trunk.parameters(), fresh) > 1e-3  # the actor learned meanwhile


def test_pixel_sac_learns_an_action_that_only_the_image_tells():
    """A one-step task: the reward is the action's agreement with the frame's colour (+1 white,
    -1 black); the state is noise. Only an encoder that carries the image to the actor through
    the critic's training solves it."""
    torch.set_num_threads(1)
    sac = SAC(SPEC, 1, 1.0, CFG, seed=3)
    rng = np.random.default_rng(3)
    rb = ReplayBuffer(4096, SPEC, 1)
    g = torch.Generator().manual_seed(3)
    for it in range(60):
        o, white = _obs(rng, 32)
        a = sac.act(o) if it >= 5 else rng.uniform(-1, 1, (32, 1)).astype(np.float32)
        r = np.where(white, 1.0, -1.0) * a[:, 0]
        rb.add(o, a, r, o, np.ones(32))  # done: the reward is the whole return
        sac.update(rb.sample(8, 32, g))
    test, white = _obs(np.random.default_rng(99), 200)
    a = sac.act(test, deterministic=True)[:, 0]
    agree = float(np.mean(np.sign(a) == np.where(white, 1.0, -1.0)))
    assert agree > 0.95, f"the actor agrees with the frame on {agree:.2f} of 200 observations"


def test_a_pixel_sac_checkpoint_and_its_exported_actor_act_the_same(tmp_path):
    a = SAC(SPEC, 2, 1.0, CFG, seed=0)
    rng = np.random.default_rng(0)
    rb = ReplayBuffer(128, SPEC, 2)
    o, _ = _obs(rng, 32)
    rb.add(o, rng.uniform(-1, 1, (32, 2)), rng.normal(size=32), o, np.zeros(32))
    a.update(rb.sample(3, 16, torch.Generator().manual_seed(0)))
    torch.save(a.state_dict(), tmp_path / "sac.pt")
    b = SAC(SPEC, 2, 1.0, CFG, seed=1)
    b.load_state_dict(torch.load(tmp_path / "sac.pt", weights_only=True))
    test, _ = _obs(np.random.default_rng(5), 8)
    np.testing.assert_array_equal(a.act(test, deterministic=True), b.act(test, deterministic=True))
    # the actor's own weights carry the image encoder: what deployment loads
    actor = make_actor(SPEC, 2, 1.0, CFG)
    actor.load_state_dict(a.actor.state_dict())
    with torch.no_grad():
        t = {k: torch.as_tensor(v) for k, v in test.items()}
        mine, _ = actor.sample(t, deterministic=True)
    np.testing.assert_allclose(mine.numpy(), a.act(test, deterministic=True), rtol=0, atol=1e-6)
    # the same seed and batches give the same update (the shifts come from SAC's own stream)
    c, d = SAC(SPEC, 2, 1.0, CFG, seed=4), SAC(SPEC, 2, 1.0, CFG, seed=4)
    m1 = c.update(rb.sample(2, 16, torch.Generator().manual_seed(2)))
    m2 = d.update(rb.sample(2, 16, torch.Generator().manual_seed(2)))
    assert m1 == m2


def test_strides_that_shrink_the_image_away_are_one_line():
    cfg = ImageEncoderConfig(strides=(2, 2, 2, 2))
    with pytest.raises(PSSError, match=r"field 'sac.image.strides' \[2, 2, 2, 2\] shrink a 16x16"):
        ObservationEncoder(SPEC, cfg)


def test_each_gradient_step_shifts_s_and_s_prime_with_their_own_offsets(monkeypatch):
    import pss.rl.sac as sac_module

    calls = []
    real = sac_module.random_shift

    def recording(img, pad, shifts):
        calls.append((pad, shifts.clone()))
        return real(img, pad, shifts)

    monkeypatch.setattr(sac_module, "random_shift", recording)
    sac = SAC(SPEC, 1, 1.0, CFG, seed=0)
    rng = np.random.default_rng(2)
    rb = ReplayBuffer(256, SPEC, 1)
    o, _ = _obs(rng, 64)
    rb.add(o, rng.uniform(-1, 1, (64, 1)), rng.normal(size=64), o, np.zeros(64))
    batch = rb.sample(3, 32, torch.Generator().manual_seed(0))
    m_shift = sac.update(batch)
    assert len(calls) == 3 * 2  # U steps x (s, s'), one camera
    assert all(pad == 2 and s.shape == (32, 2) for pad, s in calls)
    assert all(int(s.min()) >= 0 and int(s.max()) <= 4 for _, s in calls)
    assert not torch.equal(calls[0][1], calls[1][1])  # s and s' shifted differently
    assert not torch.equal(calls[0][1], calls[2][1])  # and anew at each step
    plain = SAC(SPEC, 1, 1.0, dataclasses.replace(CFG, image=dataclasses.replace(CFG.image, shift_pad=0)), seed=0)  # fmt: skip
    calls.clear()
    m_plain = plain.update(batch)
    assert not calls and m_plain != m_shift  # pad 0: no shift, another update
