"""Shared fixtures: the DPPO reference files from ../shared and small DPPO-format datasets."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

# One intra-op thread, as the runner uses: on a 2-core machine with env workers (or other jobs)
# beside it, two OpenMP threads spin against each other and run 10-30x slower.
torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]

# Offscreen camera frames (tests/envs/test_cameras.py): MuJoCo reads its GL backend once, at its
# first import, which any env test may make first; EGL is Mesa's offscreen path on this CPU.
os.environ.setdefault("MUJOCO_GL", "egl")


def shared_dir() -> Path | None:
    """``../shared`` next to the checkout (CI has it), or ``$PSS_SHARED``."""
    env = os.environ.get("PSS_SHARED")
    for cand in ([Path(env)] if env else []) + [ROOT.parent / "shared", ROOT / "shared"]:
        if (cand / "fixtures").is_dir():
            return cand
    return None


@pytest.fixture(scope="session")
def dppo_fixtures() -> Path:
    s = shared_dir()
    if s is None or not (s / "fixtures" / "dppo").is_dir():
        pytest.skip("DPPO fixtures not found: ../shared/fixtures/dppo is absent (set PSS_SHARED)")
    return s / "fixtures" / "dppo"


def write_dppo_dataset(
    directory: Path,
    n_traj: int = 12,
    obs_dim: int = 5,
    action_dim: int = 3,
    length: tuple[int, int] = (20, 40),
    seed: int = 0,
    normalized: bool = False,
    with_val: bool = False,
) -> Path:
    """A learnable synthetic dataset in DPPO's layout: action = tanh(W s) + small noise,
    raw (unnormalized) unless ``normalized``."""
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(action_dim, obs_dim))
    lengths = rng.integers(length[0], length[1], size=n_traj)
    states, actions = [], []
    for n in lengths:
        s = np.cumsum(rng.normal(scale=0.3, size=(n, obs_dim)), axis=0) + 5.0  # all positive
        a = np.tanh(s @ W.T / obs_dim) * 2.0 - 3.0 + 0.01 * rng.normal(size=(n, action_dim))
        states.append(s)
        actions.append(a)
    S, A = np.concatenate(states), np.concatenate(actions)
    directory.mkdir(parents=True, exist_ok=True)
    if normalized:
        from pss.data.normalization import Normalization

        norm = Normalization.from_data(S, A)
        norm.save(directory / "normalization.npz")
        S, A = norm.normalize_obs(S), norm.normalize_action(A)
    n_tr = n_traj - 2 if with_val else n_traj
    cut = int(lengths[:n_tr].sum())

    def dump(name, s, a, ls):
        np.savez_compressed(
            directory / name,
            states=s.astype(np.float32),
            actions=a.astype(np.float32),
            rewards=np.zeros(len(s), np.float32),
            terminals=np.zeros(len(s), bool),
            traj_lengths=ls,
        )

    dump("train.npz", S[:cut], A[:cut], lengths[:n_tr])
    if with_val:
        dump("val.npz", S[cut:], A[cut:], lengths[n_tr:])
    return directory


@pytest.fixture()
def tiny_dataset(tmp_path: Path) -> Path:
    return write_dppo_dataset(tmp_path / "data")
