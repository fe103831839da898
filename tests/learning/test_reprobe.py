"""The re-probed basis (adapt = reprobe, docs/adaptive.md): the learner measures the Gram again
over its newest replay states, steers along the new top-k aligned to the old one, re-expresses
every stored action from the latents the replay keeps, and a checkpoint carries the basis
through a resume."""

import json

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.learning.learner import Learner
from pss.learning.reprobe import Reprobe
from pss.observation import ObservationSpec
from pss.rl.replay import ReplayBuffer
from pss.rl.sac import SACConfig
from pss.steering.adaptive import aligned
from pss.steering.basis import SteeringBasis
from pss.steering.latent_map import LatentMap
from tests.switching_generator import D, K, SwitchingGenerator, projector, states

TINY = SACConfig(hidden=(8, 8), batch_size=4)
BOUND = 1.5


def _learner(tmp_path, gen, every=20, reprobe=True, capacity=200, n_states=16):
    # the run's global basis: regime 2's directions (as if probed where s_0 < 0)
    rest = np.linalg.qr(np.concatenate([gen.top2, np.eye(D)], 1))[0][:, K:]
    V = np.concatenate([gen.top2, rest], 1)
    basis = SteeringBasis(V, K, "top", checkpoint_hash="switching")
    return Learner(
        tmp_path,
        ObservationSpec.state(3),
        LatentMap(gen, basis, BOUND, seed=1),
        TINY,
        gradient_steps_per_step=0.0,
        warmup_steps=0,
        replay_capacity=capacity,
        tensorboard=False,
        reprobe=Reprobe(every, states=n_states, delta=0.05, method="fd", seed=3)
        if reprobe
        else None,
    )


def _step(learner, s, seed, scale=1.0):
    """One observed step at states ``s``; the replay keeps ``scale`` times the decoded latents
    (a scale above 1 makes the re-expressed actions leave the bound)."""
    rng = np.random.default_rng(seed)
    z = learner.act(s)
    w = scale * learner.noise(z).numpy()
    learner.observe(
        s, z, rng.normal(size=len(s)), s, np.zeros(len(s)), env_steps=4 * len(s), noise=w
    )
    return w


def test_a_reprobe_follows_the_visited_states_and_reexpresses_the_replay(tmp_path):
    gen = SwitchingGenerator()
    learner = _learner(tmp_path, gen)
    old = learner.latent.basis.Vk.copy()
    ws = [_step(learner, states(4, +1, seed=i), i, scale=3.0) for i in range(2)]  # 32 env steps
    # due at 20 env steps: the second step re-probed over regime 1's states
    assert learner.reprobe.count == 1 and learner.reprobe.next_at == 32 + 20
    new = learner.latent.basis.Vk
    np.testing.assert_allclose(projector(new), projector(gen.top1), atol=1e-4)
    # the new top-k is aligned to the old one (Procrustes), not the eigenvectors' own frame
    torch.testing.assert_close(
        aligned(torch.as_tensor(new), torch.as_tensor(old)), torch.as_tensor(new)
    )
    # every stored action is now z = clip(V_k^T w) of the latent it decoded to
    w = np.concatenate(ws)
    assert (np.abs(w @ new) > BOUND).any()  # some coordinates are clipped back into the box
    np.testing.assert_allclose(
        learner.replay.action[:8].numpy(), np.clip(w @ new, -BOUND, BOUND), atol=1e-5
    )
    # and the next decodes steer along the new basis
    z = learner.act(states(3, +1, 9))
    np.testing.assert_allclose(learner.noise(z).double().numpy() @ new, z, atol=1e-5)
    line = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()][-1]
    assert line["event"] == "reprobe" and line["adapt/reprobe"] == 1.0
    assert line["adapt/decodes"] == 8 * (D + 1)  # the 8 transitions the replay held
    assert line["adapt/energy_new"] > 0.99 > line["adapt/energy_old"] + 0.5


def test_a_reprobe_measures_the_newest_states_of_a_wrapped_replay_aligned_to_the_last_basis(
    tmp_path,
):
    gen = SwitchingGenerator()
    # capacity 14, 8 states a re-probe: the ring wraps, and only the newest rows may count (the
    # slots [6, 14) would hold two rows of regime 2)
    learner = _learner(tmp_path, gen, every=40, capacity=14, n_states=8)
    for i in range(3):  # 48 env steps of regime 2 (the run's own basis): a first re-probe
        _step(learner, states(4, -1, seed=i), i)
    assert learner.reprobe.count == 1
    first = learner.latent.basis.Vk.copy()
    np.testing.assert_allclose(projector(first), projector(gen.top2), atol=1e-4)
    for i in range(3, 6):  # then regime 1, re-probed at 96 env steps over its 8 newest rows
        _step(learner, states(4, +1, seed=i), i)
    assert learner.reprobe.count == 2 and learner.replay.ptr == 10
    second = learner.latent.basis.Vk
    np.testing.assert_allclose(projector(second), projector(gen.top1), atol=1e-4)
    # aligned to the basis it replaced, not to the run's first one
    torch.testing.assert_close(
        aligned(torch.as_tensor(second), torch.as_tensor(first)),
        torch.as_tensor(second),
        atol=1e-6,
        rtol=0,
    )


def test_the_reprobed_basis_and_its_schedule_survive_a_resume(tmp_path):
    gen = SwitchingGenerator()
    learner = _learner(tmp_path, gen)
    for i in range(2):
        _step(learner, states(4, +1, seed=i), i)
    learner.checkpoint()
    V, actions = learner.latent.basis.V.copy(), learner.replay.action[:8].clone()
    learner.close()
    again = _learner(tmp_path, gen)
    assert not np.allclose(again.latent.basis.V, V)  # fresh: the global basis
    again.resume()
    np.testing.assert_allclose(again.latent.basis.V, V)
    assert (again.reprobe.count, again.reprobe.next_at) == (1, 52)
    torch.testing.assert_close(again.replay.action[:8], actions)
    torch.testing.assert_close(again.replay.noise[:8], learner.replay.noise[:8])
    # and it decodes along it (the map's own tensors were replaced, not only its record)
    z = np.full((2, K), 0.5, np.float32)
    np.testing.assert_allclose(again.noise(z).double().numpy() @ V[:, :K], z, atol=1e-5)


def test_nothing_is_reprobed_during_the_warm_up_or_without_the_schedule(tmp_path):
    gen = SwitchingGenerator()
    fixed = _learner(tmp_path / "a", gen, reprobe=False)
    before = fixed.latent.basis.V.copy()
    for i in range(3):
        _step(fixed, states(4, +1, seed=i), i)
    np.testing.assert_array_equal(fixed.latent.basis.V, before)
    assert fixed.replay.noise is None  # a fixed basis keeps the replay as it was
    warm = _learner(tmp_path / "b", gen)
    warm.warmup_steps = 5
    for i in range(3):
        _step(warm, states(4, +1, seed=i), i)  # 48 env steps, all in the warm-up
    assert warm.reprobe.count == 0
    for i in range(3, 6):  # the warm-up ends with the 5th step (80 env steps): the re-probe due
        # since 20 comes then
        _step(warm, states(4, +1, seed=i), i)
    assert warm.reprobe.count == 1 and warm.reprobe.next_at == 80 + 20


def test_a_replay_that_keeps_latents_refuses_a_batch_without_them(tmp_path):
    rb = ReplayBuffer(10, ObservationSpec.state(3), K, noise_dim=D)
    s = np.zeros((2, 3), np.float32)
    with pytest.raises(PSSError, match=r"replay 'noise' must have shape \[2, 8\]"):
        rb.add(s, np.zeros((2, K)), np.zeros(2), s, np.zeros(2))
    w = np.random.default_rng(0).normal(size=(2, D)).astype(np.float32)
    rb.add(s, np.zeros((2, K)), np.zeros(2), s, np.zeros(2), noise=w)
    rb.save(tmp_path / "r.npz")
    back = ReplayBuffer(10, ObservationSpec.state(3), K, noise_dim=D)
    back.load(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.noise[:2].numpy(), w)
    plain = ReplayBuffer(10, ObservationSpec.state(3), K)
    plain.load(tmp_path / "r.npz")  # a buffer without latents reads the same file's transitions
    with pytest.raises(PSSError, match="does not match"):
        ReplayBuffer(10, ObservationSpec.state(3), K, noise_dim=D + 1).load(tmp_path / "r.npz")
