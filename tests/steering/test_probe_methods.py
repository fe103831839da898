"""The probe's three methods (pss.steering.probe): forward differences (the reference), the exact
Jacobian by forward-mode autodiff for a local torch base, and the sketch for a black-box base,
with their decode counts in spectrum.json."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.steering.probe import (
    decode_along,
    jacobian_responses,
    response_matrices,
    response_spectrum,
)
from tests.linear_generator import LinearGenerator, known_matrix


def _small_base(family="diffusion", seed=0):
    from pss.data.normalization import Normalization
    from pss.generators.checkpoint import make_generator
    from pss.generators.config import BackboneConfig, GeneratorConfig, SamplerConfig

    cfg = GeneratorConfig(
        family,
        BackboneConfig(obs_dim=6, horizon=3, action_dim=4, mlp_dims=(32, 32, 32)),
        SamplerConfig(denoising_steps=10, ddim_steps=4, flow_steps=4),
    )
    torch.manual_seed(seed)
    gen = make_generator(cfg)
    gen.normalization = Normalization.from_data(np.random.randn(20, 6), np.random.randn(20, 4))
    return gen


@pytest.mark.parametrize("family", ["diffusion", "flow"])
def test_the_jacobian_is_the_limit_of_the_forward_differences(family):
    gen = _small_base(family)
    states = torch.randn(5, 6, generator=torch.Generator().manual_seed(1))
    w = 0.3 * torch.randn(5, 12, generator=torch.Generator().manual_seed(2))
    J = jacobian_responses(gen, states, w, max_batch=24)  # 2 states per dual decode
    assert J.shape == (5, 12, 12) and J.dtype == torch.float64
    errs = [
        float((response_matrices(gen, states, w, delta) - J).abs().max()) for delta in (1e-1, 1e-2)
    ]
    # forward differences converge to it at first order in the step (float32 decodes)
    assert errs[1] < 0.3 * errs[0] and errs[1] < 1e-2 * float(J.abs().max()) + 1e-4, errs


def test_the_jacobian_of_a_visual_base_reads_its_frames():
    from pss.generators.checkpoint import make_generator
    from tests.generators.test_visual_base import observation, visual_config

    torch.manual_seed(0)
    gen = make_generator(visual_config())
    obs, w = observation(n=3), 0.3 * torch.randn(3, 4)
    J = jacobian_responses(gen, obs, w)
    fd = response_matrices(gen, obs, w, 1e-2)
    assert J.shape == (3, 4, 4) and float((fd - J).abs().max()) < 0.05 * float(J.abs().max())
    other = {**obs, "image.cam": observation(n=3, seed=9)["image.cam"]}
    assert not torch.allclose(jacobian_responses(gen, other, w), J)


def test_the_jacobian_refuses_a_base_without_gradients_here():
    M, _ = known_matrix(6, 6, [3, 1])
    with pytest.raises(PSSError, match="field 'method': 'jacobian' differentiates a local torch"):
        jacobian_responses(
            LinearGenerator(M, 2, 3, 2), np.zeros((2, 2), np.float32), np.zeros((2, 6))
        )


def test_the_sketch_recovers_a_low_rank_response_with_far_fewer_decodes():
    # f = M w with M of rank 3: the top-3 subspace is V's first three columns
    M, V = known_matrix(40, 40, [5.0, 3.0, 2.0], seed=3)
    gen = LinearGenerator(M * 0.02, 2, 10, 4)  # small enough never to clamp
    states = np.zeros((16, 2), np.float32)
    w = np.zeros((16, 40), np.float32)
    rows = []
    real = gen.decode
    gen.decode = lambda o, w_: rows.append(len(w_)) or real(o, w_)  # count what is decoded
    spec = response_spectrum(gen, states, w, 0.05, method="sketch", k=3, directions=12, seed=0)
    assert spec.meta["method"] == "sketch" and spec.meta["ritz"] == 6
    assert sum(rows) == spec.meta["decodes"] == 16 * (2 + 12 + 6) < 16 * 41 // 2
    rows.clear()
    fd = response_spectrum(gen, states, w, 0.05, method="fd")
    assert fd.meta["method"] == "fd" and sum(rows) == fd.meta["decodes"] == 16 * 41
    # the same seed gives the same basis; another draws other directions
    again = response_spectrum(gen, states, w, 0.05, method="sketch", k=3, directions=12, seed=0)
    np.testing.assert_array_equal(again.eigenvectors, spec.eigenvectors)
    other = response_spectrum(gen, states, w, 0.05, method="sketch", k=3, directions=12, seed=1)
    assert other.meta["trace_estimate"] != spec.meta["trace_estimate"]
    # descending, the unresolved tail even and never above a resolved value, the Gram whole
    lam = spec.eigenvalues
    assert np.all(np.diff(lam) <= 1e-12) and np.ptp(lam[6:]) == 0
    rest = max(spec.meta["trace_estimate"] - lam[:6].sum(), 0.0)
    assert lam[6] == pytest.approx(min(rest / 34, lam[5]))
    Q = spec.eigenvectors
    np.testing.assert_allclose(spec.gram, (Q * lam) @ Q.T, atol=1e-10)
    top = spec.eigenvectors[:, :3]
    cos = np.linalg.svd(top.T @ V[:, :3], compute_uv=False)
    assert cos.min() > 0.999  # the largest principal angle is below 2.6 degrees
    np.testing.assert_allclose(spec.eigenvalues[:3], fd.eigenvalues[:3], rtol=1e-3)
    # E(k) divides by Hutchinson's trace estimate from 192 directions: a few % off here
    assert spec.energy_at(3) == pytest.approx(1.0, abs=0.1)
    assert spec.meta["trace_estimate"] == pytest.approx(float(fd.eigenvalues.sum()), rel=0.15)
    np.testing.assert_allclose(Q.T @ Q, np.eye(40), atol=1e-8)  # a whole orthonormal basis


def test_the_sketch_keeps_no_more_ritz_directions_than_the_chunk_has_numbers():
    M, _ = known_matrix(4, 20, [2.0, 1.0], seed=2)  # a 4-number chunk, D = 20
    gen = LinearGenerator(M * 0.05, 2, 2, 2)
    spec = response_spectrum(
        gen, np.zeros((8, 2), np.float32), np.zeros((8, 20), np.float32), method="sketch", k=8
    )
    assert spec.meta["ritz"] == 4 and spec.eigenvectors.shape == (20, 20)
    assert spec.meta["decodes"] == 8 * (2 + 64 + 4)


def test_the_jacobian_method_through_the_spectrum_and_an_unknown_method():
    gen = _small_base()
    states = torch.randn(4, 6, generator=torch.Generator().manual_seed(3))
    w = 0.3 * torch.randn(4, 12, generator=torch.Generator().manual_seed(4))
    spec = response_spectrum(gen, states, w, method="jacobian")
    assert spec.meta["method"] == "jacobian" and spec.meta["decodes"] == 4 * 12
    J = jacobian_responses(gen, states, w)
    np.testing.assert_allclose(
        spec.gram, (torch.einsum("nim,njm->ij", J, J) / 4).numpy(), atol=1e-12
    )
    with pytest.raises(PSSError, match=r"field 'method' must be one of fd, jacobian, sketch"):
        response_spectrum(gen, states, w, method="adjoint")


def test_the_jacobian_is_torch_func_s_jacobian_not_a_difference():
    from torch.func import jacfwd

    gen = _small_base("flow")
    states = torch.randn(2, 6, generator=torch.Generator().manual_seed(5))
    w = 0.3 * torch.randn(2, 12, generator=torch.Generator().manual_seed(6))
    J = jacobian_responses(gen, states, w)
    for j in range(2):
        s_j = states[j : j + 1]
        want = jacfwd(lambda x, s_j=s_j: gen._decode(s_j, x[None]).reshape(-1))(w[j])
        torch.testing.assert_close(J[j], want.T.double(), atol=1e-5, rtol=1e-5)


def test_the_sketch_s_basis_captures_the_reference_energy_on_the_shipped_base():
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    gen = load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))
    g = torch.Generator().manual_seed(0)
    states, w = torch.randn(32, 28, generator=g).clamp(-1, 1), torch.randn(32, 16, generator=g)
    fd = response_spectrum(gen, states, w, 0.05, method="fd")
    sk = response_spectrum(gen, states, w, 0.05, method="sketch", k=4, directions=8, seed=1)
    C = fd.gram
    captured = np.trace(sk.eigenvectors[:, :4].T @ C @ sk.eigenvectors[:, :4]) / np.trace(C)
    # the reference's energy in the sketch's top 4 (0.80 measured), against the reference's own
    # top 4 (0.88) and a random 4 of 16 directions (4 / 16 on average): 8 directions a state
    # where fd takes 17 leave a gap that the benchmark's rows measure
    assert captured > 0.85 * fd.energy_at(4), (captured, fd.energy_at(4))
    assert captured > 2.5 * 4 / 16


def test_decode_along_the_coordinates_is_the_forward_difference_probe():
    gen = _small_base()
    states = torch.randn(3, 6, generator=torch.Generator().manual_seed(7))
    w = torch.randn(3, 12, generator=torch.Generator().manual_seed(8))
    eye = torch.eye(12, dtype=torch.float64).expand(3, 12, 12)
    out = decode_along(gen, states, w, eye, 0.05, max_batch=5)  # batches cut across states
    torch.testing.assert_close(out, response_matrices(gen, states, w, 0.05), atol=1e-5, rtol=0)


def test_decode_along_is_the_directional_difference():
    M, _ = known_matrix(6, 6, [3, 2, 1], seed=1)
    gen = LinearGenerator(M * 0.1, 2, 3, 2)
    dirs = torch.randn(2, 3, 6, dtype=torch.float64)
    out = decode_along(gen, np.zeros((2, 2), np.float32), torch.zeros(2, 6), dirs, 0.1)
    want = torch.einsum("md,nkd->nkm", torch.as_tensor(M * 0.1), dirs)
    torch.testing.assert_close(out, want, atol=1e-5, rtol=1e-4)


def test_pss_probe_method_is_stated_and_a_least_basis_needs_the_whole_spectrum(tmp_path, capsys):
    pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")
    from pss.cli import main

    args = ["probe", "--task", "fetch-pick-place", "--n", "8", "--n-envs", "2", "--no-progress"]
    assert (
        main([*args, "--method", "sketch", "--directions", "6", "--out", str(tmp_path / "s")]) == 0
    )
    spec = json.loads((tmp_path / "s" / "spectrum.json").read_text())
    assert spec["method"] == "sketch" and spec["decodes"] == 8 * 7 + 8 * 17
    assert spec["task"] == "fetch-pick-place" and len(spec["eigenvalues"]) == 16
    assert "sketch, 192 decodes" in capsys.readouterr().out
    rc = main([*args, "--method", "sketch", "--basis", "least", "--out", str(tmp_path / "l")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and "field 'basis': 'least' needs the whole spectrum" in err[-1]
    assert not (tmp_path / "l").exists()  # refused before anything was written
