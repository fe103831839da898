"""`pss probe`: on a decoder with a known response subspace it reports that subspace and its
E(k); on the built-in Fetch base it writes the files, a valid spectrum, and the progress bar
changes nothing that is measured."""

import json

import numpy as np
import pytest

from pss.cli import main

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


def _probe(out, *extra):
    args = ["probe", "--task", "fetch-pick-place", "--out", str(out), "--n", "8", "--n-envs", "2"]
    assert main([*args, "--json", *extra]) == 0


def test_probe_writes_spectrum_and_basis_and_is_deterministic(tmp_path, capsys):
    _probe(tmp_path / "a")
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads((tmp_path / "a" / "spectrum.json").read_text())
    assert printed["eigenvalues"] == saved["eigenvalues"]
    d = saved["D"]
    ev, energy = np.array(saved["eigenvalues"]), np.array(saved["energy"])
    assert len(ev) == len(energy) == d == 16  # Fetch pick-place: H = 4, A = 4
    assert np.all(np.diff(ev) <= 1e-12) and ev[-1] >= -1e-9  # sorted, PSD Gram matrix
    assert np.all(np.diff(energy) >= -1e-12) and energy[-1] == pytest.approx(1.0)
    assert saved["N"] == 8 and saved["delta"] == 0.05
    assert (tmp_path / "a" / "spectrum.png").stat().st_size > 0
    assert (tmp_path / "a" / "basis.npz").exists()

    _probe(tmp_path / "b", "--no-progress")
    again = json.loads((tmp_path / "b" / "spectrum.json").read_text())
    assert again["eigenvalues"] == saved["eigenvalues"]


SING = [3.0, 2.5, 2.0, 1.5, 1.2, 1.0, 0.8, 0.6, 0.05, 0.04, 0.03, 0.02, 0.01, 0.01, 0.005, 0.001]


def test_probe_cli_finds_a_known_subspace(tmp_path, monkeypatch, capsys):
    """A linear decoder f(s, w) = 0.02 M w with M's singular values SING: the probe's Gram
    matrix is (0.02 M)^T (0.02 M), so E(8) = sum of the top-8 s^2 over all s^2 and the basis
    spans M's top-8 right singular vectors. A decoder that ignored its noise would fail here."""
    import pss.generators.bases as bases
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint
    from tests.linear_generator import LinearGenerator, known_matrix

    real = load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))
    M, V = known_matrix(16, 16, SING, seed=3)
    gen = LinearGenerator(0.02 * M, obs_dim=28, horizon=4, action_dim=4)
    gen.normalization = real.normalization  # rollouts of the probe need the task's statistics
    monkeypatch.setattr(
        bases, "load_frozen_base", lambda *a, **k: (gen, tmp_path / "linear.pt", "fetch-pick-place")
    )
    _probe(tmp_path / "lin")
    saved = json.loads(capsys.readouterr().out)
    s2 = np.square(SING)
    assert saved["energy"][7] == pytest.approx(s2[:8].sum() / s2.sum(), abs=1e-4)
    assert saved["energy"][7] > 0.5
    np.testing.assert_allclose(saved["eigenvalues"], 0.02**2 * s2, rtol=1e-3, atol=1e-9)
    Vk = np.load(tmp_path / "lin" / "basis.npz")["V"][:, :8]
    # the same subspace: the projector onto V_k equals the projector onto M's top-8 directions
    np.testing.assert_allclose(Vk @ Vk.T, V[:, :8] @ V[:, :8].T, atol=1e-4)
