"""A generator with a closed form, ``f(s, w) = clamp(M w)``, for testing the probe and the latent envs."""

import numpy as np
import torch

from pss.generators.base import batch_size, check_decode_inputs
from pss.observation import ObservationSpec


class LinearGenerator:
    def __init__(
        self,
        M: np.ndarray,
        obs_dim: int,
        horizon: int,
        action_dim: int,
        bias: np.ndarray | None = None,
        observation_spec: ObservationSpec | None = None,
    ):
        assert M.shape[0] == horizon * action_dim
        self.M = torch.as_tensor(M, dtype=torch.float32)
        self.bias = (
            torch.zeros(M.shape[0]) if bias is None else torch.as_tensor(bias, dtype=torch.float32)
        )
        self.obs_dim, self.noise_dim, self.horizon, self.action_dim = (
            obs_dim,
            M.shape[1],
            horizon,
            action_dim,
        )
        self.device = torch.device("cpu")
        self.metadata = {"checkpoint_hash": "linear"}
        self.family = "linear"
        self.normalization = None
        self.noise_shape = (M.shape[1],)
        self.nfe = 1
        self.observation_spec = observation_spec or ObservationSpec.state(obs_dim)
        assert self.observation_spec.vector_dim == obs_dim

    def close(self):
        pass

    def decode(self, obs, noise):
        o, w = check_decode_inputs(self, obs, noise)
        return (w @ self.M.T + self.bias).clamp(-1, 1).view(-1, self.horizon, self.action_dim)

    def sample(self, obs, generator=None):
        return self.decode(obs, torch.randn(batch_size(obs), self.noise_dim, generator=generator))


def known_matrix(
    m: int, d: int, singular: list[float], seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``M [m, d] = U diag(s) V^T`` with random orthonormal U, V; returns (M, V)."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(d, d)))
    S = np.zeros((m, d))
    S[: len(singular), : len(singular)] = np.diag(singular)
    return U @ S @ V.T, V
