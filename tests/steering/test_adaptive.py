"""State-adaptive bases (docs/adaptive.md): Procrustes alignment, the clustered and local
bases on a generator whose response switches with the state, and the latent map that draws
the complement in each state's own orthogonal complement."""

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.steering.adaptive import (
    ClusteredBasis,
    LocalBasis,
    aligned,
    fit_clusters,
    procrustes_rotation,
    top_subspaces,
)
from pss.steering.basis import SteeringBasis
from pss.steering.latent_map import LatentMap
from pss.steering.probe import response_matrices
from tests.switching_generator import D, K, SwitchingGenerator, projector, states


def test_procrustes_undoes_a_rotation_inside_the_span_and_keeps_the_span():
    rng = np.random.default_rng(1)
    ref = torch.as_tensor(np.linalg.qr(rng.normal(size=(D, K)))[0])
    R = torch.as_tensor(np.linalg.qr(rng.normal(size=(K, K)))[0])
    U = ref @ R  # the same span, other coordinates (a sign flip and a rotation)
    torch.testing.assert_close(aligned(U, ref), ref)
    Q = procrustes_rotation(U, ref)
    torch.testing.assert_close(Q.T @ Q, torch.eye(K, dtype=Q.dtype))
    # another span: the alignment keeps that span, whatever it does to the coordinates
    other = torch.as_tensor(np.linalg.qr(rng.normal(size=(D, K)))[0])
    np.testing.assert_allclose(projector(aligned(other, ref)), projector(other), atol=1e-10)


def test_top_subspaces_are_the_leading_eigenvectors_with_their_energy():
    rng = np.random.default_rng(2)
    Q = np.linalg.qr(rng.normal(size=(D, D)))[0]
    lam = np.array([5.0, 3.0, 1, 0.5, 0.2, 0.1, 0.1, 0.1])
    C = torch.as_tensor((Q * lam) @ Q.T)[None]
    U, energy = top_subspaces(C, K)
    np.testing.assert_allclose(projector(U[0]), projector(Q[:, :K]), atol=1e-10)
    # largest first: column i is the i-th eigenvector (up to its sign)
    np.testing.assert_allclose(np.abs(U[0].numpy().T @ Q[:, :K]), np.eye(K), atol=1e-10)
    assert float(energy[0]) == pytest.approx(8.0 / lam.sum())
    _, dead = top_subspaces(torch.zeros(1, D, D, dtype=torch.float64), K)
    assert torch.isnan(dead).all()  # no response energy: no share to report


def test_clusters_find_each_regimes_own_directions_and_route_states_to_them():
    gen = SwitchingGenerator()
    s = np.concatenate([states(40, +1, 0), states(40, -1, 1)])
    w = np.random.default_rng(3).standard_normal((80, D)).astype(np.float32)
    R = response_matrices(gen, s, w)
    glob = np.linalg.qr(np.concatenate([gen.V1[:, :1], gen.V2[:, :1]], 1))[0]  # a mixed basis
    cl = fit_clusters(gen, s, R, glob, n_clusters=2, seed=0)
    assert cl.n_clusters == 2 and sorted(cl.meta["counts"]) == [40, 40]
    V = cl.controlled(s).double().numpy()  # [80, D, K]
    for j, want in ((0, gen.top1), (79, gen.top2)):
        np.testing.assert_allclose(projector(V[j]), projector(want), atol=1e-5)
        # in the frame of its span closest to the global basis (Procrustes)
        Vj = torch.as_tensor(V[j])
        torch.testing.assert_close(aligned(Vj, torch.as_tensor(glob)), Vj, atol=1e-6, rtol=0)
    # every state of a regime is routed to that regime's basis
    a = cl.assign(s)
    assert len(set(a[:40])) == 1 and len(set(a[40:])) == 1 and a[0] != a[79]
    assert min(cl.meta["energy"]) > 0.99  # each cluster's top-2 holds its response


def test_a_clustered_basis_round_trips_and_refuses_another_checkpoint(tmp_path):
    gen = SwitchingGenerator()
    s = np.concatenate([states(10, +1), states(10, -1)])
    R = response_matrices(gen, s, np.zeros((20, D), np.float32))
    cl = fit_clusters(gen, s, R, gen.V1, 2, seed=4)
    cl.save(tmp_path / "clusters.npz", "switching")
    back = ClusteredBasis.load(gen, tmp_path / "clusters.npz", "switching")
    torch.testing.assert_close(back.controlled(s), cl.controlled(s))
    with pytest.raises(PSSError, match="fit on checkpoint switching"):
        ClusteredBasis.load(gen, tmp_path / "clusters.npz", "other")
    with pytest.raises(PSSError, match=r"\[B, 3\]"):
        cl.assign(np.zeros((2, 5), np.float32))


def test_a_local_basis_is_each_states_own_top_k_aligned_to_the_global_one():
    gen = SwitchingGenerator()
    glob = np.linalg.qr(np.concatenate([gen.V1[:, :1], gen.V2[:, :1]], 1))[0]
    local = LocalBasis(gen, glob, draws=2, seed=0)
    s = np.concatenate([states(3, +1), states(3, -1)])
    V = local.controlled(s).double().numpy()
    for j in range(3):
        np.testing.assert_allclose(projector(V[j]), projector(gen.top1), atol=1e-5)
        np.testing.assert_allclose(projector(V[3 + j]), projector(gen.top2), atol=1e-5)
    # aligned: of all orthonormal frames of the state's span, the one closest to the global
    U = torch.as_tensor(V[0])
    torch.testing.assert_close(aligned(U, torch.as_tensor(glob)), U)
    assert local.decodes == 6 * 2 * (D + 1)  # m (D + 1) decodes per state
    assert local.last_energy is not None and local.last_energy.min() > 0.99
    # a function of the state: the same state gets the same basis at every decode
    torch.testing.assert_close(local.controlled(s), local.controlled(s))


def test_a_state_without_response_keeps_the_global_directions():
    gen = SwitchingGenerator()
    gen.M1 = torch.zeros_like(gen.M1)  # regime 1 ignores the noise
    glob = np.linalg.qr(np.random.default_rng(8).normal(size=(D, K)))[0]
    V = LocalBasis(gen, glob, draws=1).controlled(np.concatenate([states(2, +1), states(2, -1)]))
    np.testing.assert_allclose(V[:2].numpy(), np.stack([glob, glob]), atol=1e-6)
    np.testing.assert_allclose(projector(V[2]), projector(gen.top2), atol=1e-5)


def test_the_local_basis_by_the_exact_jacobian_agrees_with_finite_differences():
    from tests.steering.test_probe_methods import _small_base

    gen = _small_base("flow")
    s = np.random.default_rng(9).normal(size=(4, 6)).astype(np.float32)
    glob = np.linalg.qr(np.random.default_rng(10).normal(size=(gen.noise_dim, 3)))[0]
    fd = LocalBasis(gen, glob, draws=2, delta=1e-3, seed=1).controlled(s).double()
    jac = LocalBasis(gen, glob, draws=2, method="jacobian", seed=1)
    J = jac.controlled(s).double()
    for a, b in zip(fd, J, strict=True):
        np.testing.assert_allclose(projector(a), projector(b), atol=2e-2)
    assert jac.decodes == 4 * 2 * gen.noise_dim  # m D dual decodes per state


def test_the_adaptive_map_puts_z_on_the_states_basis_and_draws_the_prior_elsewhere():
    gen = SwitchingGenerator()
    glob = SteeringBasis(np.linalg.qr(np.random.default_rng(5).normal(size=(D, D)))[0], K, "top")
    local = LocalBasis(gen, glob.Vk, draws=1)
    latent = LatentMap(gen, glob, bound=10.0, seed=0, state_basis=local)
    assert latent.follows_state
    s = np.concatenate([states(200, +1), states(200, -1)])
    z = np.random.default_rng(6).standard_normal((400, K)).astype(np.float32)
    w = latent(z, s).double().numpy()
    V = local.controlled(s).double().numpy()
    np.testing.assert_allclose(np.einsum("bdk,bd->bk", V, w), z, atol=1e-5)  # V_k(s)^T w = z
    # z ~ N(0, I) gives the prior: w's covariance is the identity (400 rows; loose bound)
    cov = np.cov(w.T)
    assert np.abs(cov - np.eye(D)).max() < 0.35
    # the complement is fresh noise: another call, another w, the same z part
    w2 = latent(z, s).double().numpy()
    assert not np.allclose(w, w2)
    np.testing.assert_allclose(np.einsum("bdk,bd->bk", V, w2), z, atol=1e-5)
    with pytest.raises(PSSError, match="needs each decode's observation"):
        latent(z)
    # the bound applies before the state's basis: V_k(s)^T w is the clipped z
    tight = LatentMap(gen, glob, bound=0.5, seed=0, state_basis=local)
    w = tight(3 * z, s).double().numpy()
    np.testing.assert_allclose(np.einsum("bdk,bd->bk", V, w), np.clip(3 * z, -0.5, 0.5), atol=1e-5)
    # a fork keeps the state basis
    assert latent.fork(3).state_basis is local


def test_set_basis_changes_the_directions_of_later_calls_only():
    gen = SwitchingGenerator()
    rng = np.random.default_rng(7)
    a = SteeringBasis(np.linalg.qr(rng.normal(size=(D, D)))[0], K, "top")
    b = SteeringBasis(np.linalg.qr(rng.normal(size=(D, D)))[0], K, "top")
    latent = LatentMap(gen, a, 2.0)
    z = np.ones((3, K), np.float32)
    np.testing.assert_allclose(latent(z).double().numpy() @ a.Vk, z, atol=1e-5)
    latent.set_basis(b)
    np.testing.assert_allclose(latent(z).double().numpy() @ b.Vk, z, atol=1e-5)
    with pytest.raises(PSSError, match="D and k"):
        latent.set_basis(SteeringBasis(np.eye(D), K + 1, "top"))
