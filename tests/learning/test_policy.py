"""The one steering policy: obs -> z -> w -> chunk, with its own streams, forked independently,
and the same streams the learner, evaluation, deployment and the robot session used before."""

import numpy as np
import torch

from pss.learning.policy import SteeringPolicy
from pss.observation import ObservationSpec
from pss.rl.sac import SAC, SACConfig
from pss.steering.basis import SteeringBasis
from pss.steering.latent_map import LatentMap
from pss.utils.common import derive_seed
from tests.linear_generator import LinearGenerator

TINY = SACConfig(hidden=(8, 8), batch_size=4)
D, K = 6, 2


def _parts(seed=0):
    rng = np.random.default_rng(seed)
    gen = LinearGenerator(rng.normal(size=(6, D)), obs_dim=3, horizon=3, action_dim=2)
    V, _ = np.linalg.qr(rng.normal(size=(D, D)))
    basis = SteeringBasis(V, K, "top", checkpoint_hash="linear")
    sac = SAC(ObservationSpec.state(3), K, 1.5, TINY, seed=0)
    obs = rng.uniform(-1, 1, (5, 3)).astype(np.float32)
    return gen, basis, sac, obs


def test_noise_puts_the_actors_z_on_the_basis_and_a_fresh_complement_beside_it():
    gen, basis, sac, obs = _parts()
    policy = SteeringPolicy.seeded(sac.actor, LatentMap(gen, basis, 1.5), seed=3)
    w = policy.noise(obs).double().numpy()
    _, z, _ = policy.last
    np.testing.assert_allclose(w @ basis.Vk, z.double().numpy(), atol=1e-5)  # Eq. pss: V_k^T w = z
    assert np.abs(w @ basis.Vperp).min() > 0  # the complement is drawn, not zero
    w2 = policy.noise(obs).double().numpy()
    assert not np.allclose(w2 @ basis.Vperp, w @ basis.Vperp)  # ... anew at every call
    # the chunk decodes the noise of that call: two forks of one seed draw the same noise,
    # one returns it, the other decodes it
    a, b = policy.fork(5), policy.fork(5)
    chunk = b(obs)
    expected = gen.decode(torch.as_tensor(obs), a.noise(obs)).numpy()
    assert chunk.shape == (5, 3, 2)
    np.testing.assert_allclose(chunk, expected, atol=1e-6)
    assert not np.allclose(chunk, b(obs))  # another complement, another chunk


def test_seeded_streams_are_the_derived_ones_and_forks_are_independent():
    gen, basis, sac, obs = _parts()
    latent = LatentMap(gen, basis, 1.5, seed=11)
    policy = SteeringPolicy.seeded(sac.actor, latent, seed=7)
    w = policy.noise(obs)
    # the actor's sample from (7, "actor"), the complement from (7, "complement")
    g = torch.Generator().manual_seed(derive_seed(7, "actor"))
    z, _ = sac.actor.sample(torch.as_tensor(obs), False, g)
    expected = LatentMap(gen, basis, 1.5, derive_seed(7, "complement"))(z)
    torch.testing.assert_close(w, expected)
    # the caller's map keeps its own stream: a copy was forked
    untouched = LatentMap(gen, basis, 1.5, seed=11)
    torch.testing.assert_close(latent(z), untouched(z))
    # two forks of one seed agree with each other, not with another seed, and leave the parent
    # where it was
    before = policy.actor_rng.get_state(), policy.latent.rng.get_state()
    a, b, c = policy.fork(1), policy.fork(1), policy.fork(2)
    torch.testing.assert_close(a.noise(obs), b.noise(obs))
    assert not torch.allclose(a.noise(obs), c.noise(obs))
    assert torch.equal(policy.actor_rng.get_state(), before[0])
    assert torch.equal(policy.latent.rng.get_state(), before[1])
    # a fork may switch to the mean action; the mean ignores the actor's stream
    m1, m2 = policy.fork(1, deterministic=True), policy.fork(2, deterministic=True)
    torch.testing.assert_close(m1.latent_action(obs), m2.latent_action(obs))


def test_the_actor_can_be_swapped_between_calls():
    gen, basis, sac, obs = _parts()
    other = SAC(ObservationSpec.state(3), K, 1.5, TINY, seed=1).actor
    policy = SteeringPolicy(sac.actor, LatentMap(gen, basis, 1.5), torch.Generator(), True)
    first = policy.latent_action(obs)
    policy.actor = other
    torch.testing.assert_close(
        policy.latent_action(obs), other.sample(torch.as_tensor(obs), True)[0]
    )
    assert not torch.allclose(first, policy.latent_action(obs))


def test_the_learner_acts_through_its_policy_on_sacs_own_stream(tmp_path):
    from pss.learning.learner import Learner

    gen, basis, _, obs = _parts()
    learner = Learner(
        tmp_path,
        ObservationSpec.state(3),
        LatentMap(gen, basis, 1.5),
        TINY,
        gradient_steps_per_step=1.0,
        warmup_steps=0,
        replay_capacity=100,
        tensorboard=False,
    )
    assert learner.policy.actor is learner.sac.actor and learner.policy.actor_rng is learner.sac.rng
    state = learner.sac.rng.get_state()
    z = learner.act(obs)
    assert learner.policy.last is not None  # it went through the policy ...
    np.testing.assert_array_equal(learner.policy.last[1].numpy(), z)
    learner.sac.rng.set_state(state)
    np.testing.assert_array_equal(z, learner.sac.act(obs))  # what SAC itself would have drawn
