"""DPPO dataset layout: windows inside trajectories, min/max statistics from +/-inf, splits."""

import numpy as np
import pytest

from pss.data.normalization import Normalization, minmax
from pss.data.npz import DatasetError, WindowBatches, load_dataset, window_starts
from pss.errors import PSSError
from tests.conftest import write_dppo_dataset


def test_windows_never_cross_a_trajectory_boundary():
    lengths = np.array([5, 2, 4])
    starts = window_starts(lengths, 3)
    # trajectory 0: rows 0..4 -> starts 0,1,2 ; trajectory 1 (len 2) too short ; trajectory 2: rows 7..10 -> 7,8
    assert starts.tolist() == [0, 1, 2, 7, 8]
    ends = np.cumsum(lengths)
    traj_of = np.searchsorted(ends, starts, side="right")
    assert np.all(starts + 3 <= ends[traj_of])


def test_window_batches_gather_consecutive_actions(tmp_path):
    d = write_dppo_dataset(tmp_path / "d", n_traj=3, normalized=True)
    ds = load_dataset(d, val_split=0)
    wb = WindowBatches(ds.train, 4)
    import torch

    obs, chunk = wb.get(torch.arange(len(wb)))
    s = wb.starts
    assert torch.equal(obs, wb.states[s])
    assert torch.equal(chunk[:, 3], wb.actions[s + 3])


def test_minmax_starts_from_infinity():
    # All-negative maxima and all-positive minima: DPPO's early script (zeros init) got these wrong.
    a = np.array([[-3.0, 2.0], [-2.0, 5.0]])
    b = np.array([[-4.0, 3.0]])
    lo, hi = minmax([a, b])
    assert lo.tolist() == [-4.0, 2.0] and hi.tolist() == [-2.0, 5.0]


def test_normalization_maps_to_unit_interval_and_back():
    rng = np.random.default_rng(0)
    S, A = rng.normal(5, 2, size=(100, 4)), rng.normal(-3, 1, size=(100, 2))
    n = Normalization.from_data(S, A)
    s, a = n.normalize_obs(S), n.normalize_action(A)
    assert s.min() == pytest.approx(-1, abs=1e-6) and s.max() == pytest.approx(1, abs=1e-5)
    np.testing.assert_allclose(n.unnormalize_action(a), A, atol=1e-5)


def test_zero_range_action_is_refused():
    n = Normalization(np.zeros(2), np.ones(2), np.array([0.0, 1.0]), np.array([1.0, 1.0]))
    with pytest.raises(PSSError, match=r"action dimension\(s\) \[1\] have zero range"):
        n.check_action_range()


def test_raw_dataset_is_normalized_and_split(tmp_path):
    d = write_dppo_dataset(tmp_path / "d", n_traj=10)
    ds = load_dataset(d, val_split=0.2, seed=3)
    assert ds.val_from == "split" and ds.val.n_traj == 2 and ds.train.n_traj == 8
    allS = np.concatenate([ds.train.states, ds.val.states])
    assert allS.min() >= -1 - 1e-6 and allS.max() <= 1 + 1e-6
    again = load_dataset(d, val_split=0.2, seed=3)
    np.testing.assert_array_equal(again.val.states, ds.val.states)


def test_val_npz_is_used_when_present(tmp_path):
    d = write_dppo_dataset(tmp_path / "d", n_traj=10, normalized=True, with_val=True)
    ds = load_dataset(d)
    assert ds.val_from == "val.npz" and ds.val.n_traj == 2


def test_missing_key_is_named(tmp_path):
    d = tmp_path / "bad"
    d.mkdir()
    np.savez(d / "train.npz", states=np.zeros((3, 2)), traj_lengths=np.array([3]))
    with pytest.raises(DatasetError, match=r"lacks key\(s\) \['actions'\]"):
        load_dataset(d)


def test_unnormalized_arrays_with_stats_file_are_refused(tmp_path):
    d = write_dppo_dataset(tmp_path / "d", n_traj=3)
    Normalization(np.zeros(5), np.ones(5), -np.ones(3), np.ones(3)).save(d / "normalization.npz")
    with pytest.raises(DatasetError, match="DPPO stores normalized arrays"):
        load_dataset(d)


def test_length_mismatch_is_reported(tmp_path):
    d = tmp_path / "bad"
    d.mkdir()
    np.savez(
        d / "train.npz",
        states=np.zeros((3, 2)),
        actions=np.zeros((3, 1)),
        traj_lengths=np.array([4]),
    )
    with pytest.raises(DatasetError, match="traj_lengths sum to 4"):
        load_dataset(d)
