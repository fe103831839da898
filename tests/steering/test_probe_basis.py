"""Closed-form checks of the probe and the steering bases."""

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.steering.basis import SteeringBasis, haar_orthogonal, make_basis
from pss.steering.probe import response_matrices, response_spectrum
from tests.linear_generator import LinearGenerator, known_matrix

SING = [3.0, 2.0, 1.5, 1.0, 0.5, 0.2, 0.1, 0.05]


def linear_case(D=12, seed=0):
    M, V = known_matrix(16, D, SING, seed)
    return LinearGenerator(0.05 * M, obs_dim=3, horizon=4, action_dim=4), V


def test_probe_recovers_spectrum_and_top_subspace():
    gen, V = linear_case()
    D = gen.noise_dim
    rng = np.random.default_rng(1)
    states, w = rng.normal(size=(64, 3)), 0.3 * rng.normal(size=(64, D))  # small: no clamping
    spec = response_spectrum(gen, states, w, delta=0.05, max_batch=100)  # several decode chunks
    expected = np.zeros(D)
    expected[: len(SING)] = (0.05 * np.array(SING)) ** 2
    np.testing.assert_allclose(spec.eigenvalues, expected, atol=1e-5)
    for k in (1, 3, 5):
        P_est = spec.eigenvectors[:, :k] @ spec.eigenvectors[:, :k].T
        P_true = V[:, :k] @ V[:, :k].T
        assert np.abs(P_est - P_true).max() < 1e-3
    np.testing.assert_allclose(spec.energy[-1], 1.0)
    assert spec.energy_at(2) == pytest.approx(
        sum(s**2 for s in SING[:2]) / sum(s**2 for s in SING), rel=1e-4
    )
    assert spec.smallest_k_for(0.95) == 4 and spec.smallest_k_for(0.9) == 3


def test_forward_difference_rows_match_the_definition():
    gen, _ = linear_case()
    s, w = torch.zeros(2, 3), torch.zeros(2, 12)
    R = response_matrices(gen, s, w, delta=0.05)
    assert R.shape == (2, 12, 16)
    i = 4
    e = torch.zeros(1, 12)
    e[0, i] = 0.05
    row = (gen.decode(s[:1], w[:1] + e) - gen.decode(s[:1], w[:1])).reshape(-1) / 0.05
    torch.testing.assert_close(R[0, i].float(), row, atol=1e-5, rtol=0)


def test_clamped_outputs_do_not_respond():
    # A saturated decoder (|Mw| >> 1 everywhere) has zero response: the probe measures the clamped chunk.
    M = np.ones((16, 4)) * 10
    gen = LinearGenerator(M, 3, 4, 4, bias=np.full(16, 5.0))
    spec = response_spectrum(gen, np.zeros((8, 3)), np.ones((8, 4)), 0.05)
    assert np.abs(spec.eigenvalues).max() < 1e-8


def test_haar_bases_are_orthonormal_and_rotation_invariant():
    rng = np.random.default_rng(0)
    D, n = 6, 4000
    Q = haar_orthogonal(D, np.random.default_rng(99))  # a fixed rotation
    firsts, rotated = [], []
    for _ in range(n):
        H = haar_orthogonal(D, rng)
        assert np.abs(H.T @ H - np.eye(D)).max() < 1e-10
        firsts.append(H[:, 0])
        rotated.append((Q @ H)[:, 0])
    X, Y = np.array(firsts), np.array(rotated)
    # uniform on the sphere: mean 0, second moment I / D, fourth moment E[x_i^4] = 3 / (D (D + 2))
    for Z in (X, Y):
        assert np.abs(Z.mean(0)).max() < 0.03
        assert np.abs(Z.T @ Z / n - np.eye(D) / D).max() < 0.02
        assert np.abs((Z**4).mean(0) - 3 / (D * (D + 2))).max() < 0.01
    # the rotated frame has the same distribution: compare the distributions of one coordinate
    qs = np.linspace(0.05, 0.95, 10)
    assert np.abs(np.quantile(X[:, 0], qs) - np.quantile(Y[:, 0], qs)).max() < 0.05


def test_latent_map_noise_is_the_prior_and_keeps_z_on_the_controlled_directions():
    """LatentMap (what the training, evaluation and robot paths call): w = V_k z + V_perp eps.
    For z ~ N(0, I_k) the moments of w are those of N(0, I_D); V_k^T w returns z exactly; the
    complement is fresh at every call and independent of z."""
    from pss.steering.latent_map import LatentMap

    gen, _ = linear_case(D=10)
    spec = response_spectrum(
        gen, np.zeros((16, 3)), np.random.default_rng(0).normal(size=(16, 10)) * 0.3
    )
    for kind in ("top", "random", "least"):
        b = make_basis(spec, 4, kind, seed=3)
        lm = LatentMap(gen, b, 1e9, seed=5)  # a bound that never clips the Gaussian z
        z = torch.randn(200_000, 4, generator=torch.Generator().manual_seed(0))
        w = lm(z).double()
        assert w.shape == (200_000, 10)
        assert w.mean(0).abs().max() < 0.01
        cov = (w.T @ w) / w.shape[0]
        assert (cov - torch.eye(10, dtype=torch.float64)).abs().max() < 0.015
        assert ((w**4).mean(0) - 3).abs().max() < 0.1  # Gaussian kurtosis (s.e. 0.022)
        Vk, Vp = torch.as_tensor(b.Vk), torch.as_tensor(b.Vperp)
        torch.testing.assert_close(w @ Vk, z.double(), atol=1e-5, rtol=0)
        eps = w @ Vp
        assert (eps.T @ z.double() / len(z)).abs().max() < 0.01  # complement independent of z
        eps2 = lm(z).double() @ Vp
        assert (eps * eps2).mean().abs() < 0.01  # redrawn, not reused
    full = LatentMap(gen, None, 1.5)
    a = torch.randn(5, 10)
    torch.testing.assert_close(full(a), a.clamp(-1.5, 1.5), atol=0, rtol=0)  # w is the action
    assert full.action_dim == 10


def test_basis_kinds_and_complement():
    gen, V = linear_case()
    spec = response_spectrum(gen, np.zeros((8, 3)), np.zeros((8, 12)))
    top, least = make_basis(spec, 3, "top"), make_basis(spec, 3, "least")
    np.testing.assert_allclose(top.Vk, spec.eigenvectors[:, :3])
    np.testing.assert_allclose(least.Vk, spec.eigenvectors[:, [11, 10, 9]])
    for b in (top, least, make_basis(spec, 3, "random", 1)):
        assert np.abs(b.Vk.T @ b.Vperp).max() < 1e-10 and b.Vperp.shape == (12, 9)
    rnd = make_basis(spec, 3, "random", 1)
    np.testing.assert_allclose(
        rnd.V, haar_orthogonal(12, np.random.default_rng(1))
    )  # the seeded Haar draw
    assert not np.allclose(make_basis(spec, 3, "random", 2).V, rnd.V)
    assert not np.allclose(rnd.Vk, top.Vk)
    full = make_basis(spec, 12, "top")
    assert full.Vperp.shape == (12, 0)
    with pytest.raises(PSSError, match=r"'k' must be in \[1, D=12\]"):
        make_basis(spec, 13)


def test_basis_round_trip_and_refusals(tmp_path):
    gen, _ = linear_case()
    spec = response_spectrum(gen, np.zeros((8, 3)), np.zeros((8, 12)), checkpoint_hash="abc")
    b = make_basis(spec, 4, "random", seed=7)
    b.save(tmp_path / "b.npz")
    c = SteeringBasis.load(tmp_path / "b.npz", expect_hash="abc", expect_dim=12)
    np.testing.assert_array_equal(b.V, c.V)
    assert c.kind == "random" and c.k == 4 and c.spectrum is not None
    with pytest.raises(PSSError, match="probed on checkpoint abc, not on this one"):
        SteeringBasis.load(tmp_path / "b.npz", expect_hash="other")
    with pytest.raises(PSSError, match="noise dimension D=12, but the generator has D=28"):
        SteeringBasis.load(tmp_path / "b.npz", expect_dim=28)


def test_a_basis_matrix_holding_nan_is_refused_before_its_orthonormality_test():
    import numpy as np
    import pytest

    from pss.errors import PSSError
    from pss.steering.basis import SteeringBasis

    V = np.eye(4)
    V[0, 0] = np.nan  # V.T @ V - I then holds NaN, and "max > 1e-5" is False for NaN
    with pytest.raises(PSSError, match="NaN or infinite"):
        SteeringBasis(V, 2, "top")
