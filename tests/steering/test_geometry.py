"""Per-state geometry against the global basis, on responses whose subspaces are known."""

import numpy as np
import pytest

from pss.errors import PSSError
from pss.steering.geometry import per_state_geometry


def responses_in(directions: np.ndarray, scales, m: int = 5, seed: int = 0) -> np.ndarray:
    """R [D, M] whose rows span exactly ``directions [D, r]`` with the given energy per
    direction: R = sum_i s_i d_i a_i^T, a_i orthonormal in R^M."""
    rng = np.random.default_rng(seed)
    a, _ = np.linalg.qr(rng.standard_normal((m, directions.shape[1])))
    return sum(s * np.outer(directions[:, i], a[:, i]) for i, s in enumerate(scales))


def test_agreeing_orthogonal_and_rotated_states():
    D, theta = 6, np.deg2rad(30.0)
    e = np.eye(D)
    V = e[:, :2]  # the global basis: e1, e2
    rotated = np.stack([np.cos(theta) * e[:, 0] + np.sin(theta) * e[:, 2], e[:, 1]], 1)
    R = np.stack(
        [
            responses_in(V, [2.0, 1.0]),  # inside the global span
            responses_in(e[:, 2:4], [1.0, 1.0]),  # orthogonal to it
            responses_in(rotated, [1.0, 1.0]),  # one direction tilted by 30 degrees
            # energy outside any 2-dim subspace: own top-2 holds 4 + 1 of 4 + 1 + 1
            responses_in(np.stack([e[:, 0], e[:, 1], e[:, 5]], 1), [2.0, 1.0, 1.0]),
        ]
    )
    g = per_state_geometry(R, V)
    np.testing.assert_allclose(g.energy_own, [1.0, 1.0, 1.0, 5 / 6], atol=1e-9)
    # tr(V^T C V) / tr C: the tilted direction keeps cos^2 of its energy
    np.testing.assert_allclose(
        g.energy_global, [1.0, 0.0, (np.cos(theta) ** 2 + 1) / 2, 5 / 6], atol=1e-9
    )
    np.testing.assert_allclose(g.angles[0], [0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(g.angles[1], [90.0, 90.0], atol=1e-5)
    np.testing.assert_allclose(g.angles[2], [0.0, 30.0], atol=1e-5)
    s = g.summary()
    assert s["states"] == 4 and s["k"] == 2
    assert s["gap_quartiles"][2] == pytest.approx(np.percentile(g.energy_own - g.energy_global, 75))


def test_the_global_basis_is_never_better_than_the_states_own():
    rng = np.random.default_rng(3)
    R = rng.standard_normal((50, 8, 12))
    V, _ = np.linalg.qr(rng.standard_normal((8, 3)))
    g = per_state_geometry(R, V)
    assert (g.energy_own >= g.energy_global - 1e-12).all()
    assert ((0 <= g.angles) & (g.angles <= 90)).all()
    assert (np.diff(g.angles, axis=1) >= -1e-9).all()  # ascending


def test_mismatched_widths_say_so():
    with pytest.raises(PSSError, match=r"\[N, D, M\] and the basis \[D, k\]"):
        per_state_geometry(np.zeros((3, 5, 2)), np.eye(4)[:, :2])


def _script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scripts" / "adaptive_geometry.py"
    spec = importlib.util.spec_from_file_location("adaptive_geometry", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    "size,ptr,cap,want",
    [(4, 4, 10, [2, 3]), (5, 2, 5, [0, 1])],  # filling; full ring whose newest row is ptr - 1
)
def test_late_states_are_the_newest_replay_rows(tmp_path, size, ptr, cap, want):
    obs = np.arange(cap, dtype=np.float32)[:, None].repeat(3, 1)[: max(size, 1)]
    (tmp_path / "checkpoints").mkdir()
    np.savez(
        tmp_path / "checkpoints" / "replay-000001.npz",
        obs=obs, size=size, ptr=ptr, capacity=cap,
    )  # fmt: skip
    late = _script().late_states(tmp_path, 2)
    assert late[:, 0].tolist() == want
