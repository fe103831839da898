"""`pss probe` on the built-in Fetch base: files written, a valid spectrum, and the progress bar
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
