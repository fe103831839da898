"""A generator whose response switches with the state, for the state-adaptive bases' tests:
``f(s, w) = M_1 w`` where ``s_0 > 0`` and ``M_2 w`` elsewhere, the two along different noise
directions."""

import numpy as np
import torch

from pss.generators.base import batch_size, check_decode_inputs
from pss.observation import ObservationSpec

D, K, H, A = 8, 2, 3, 2


def projector(U):
    U = np.asarray(U, np.float64)
    return U @ U.T


class SwitchingGenerator:
    """``f(s, w) = M_1 w`` where ``s_0 > 0`` and ``M_2 w`` elsewhere: two regimes whose
    responses lie along different noise directions (``V1``, ``V2``, the top-K of each)."""

    def __init__(self, seed=0):
        rng = np.random.default_rng(seed)
        Q, _ = np.linalg.qr(rng.normal(size=(D, D)))
        self.V1, self.V2 = Q[:, :K], Q[:, K : 2 * K]  # orthogonal to each other
        U, _ = np.linalg.qr(rng.normal(size=(H * A, H * A)))
        s = np.array([3.0, 2.0])
        # a weak response everywhere else keeps the Grams full rank
        rest = 0.05 * rng.normal(size=(H * A, D))
        self.M1 = torch.tensor(U[:, :K] * s @ self.V1.T + rest, dtype=torch.float32)
        self.M2 = torch.tensor(U[:, K : 2 * K] * s @ self.V2.T + rest, dtype=torch.float32)
        # each regime's exact top-K: the leading right singular vectors of its matrix (near
        # V1, V2; the weak response tilts them a little)
        self.top1, self.top2 = (
            np.linalg.svd(M.double().numpy())[2][:K].T for M in (self.M1, self.M2)
        )
        self.obs_dim, self.noise_dim, self.horizon, self.action_dim = 3, D, H, A
        self.device = torch.device("cpu")
        self.metadata = {"checkpoint_hash": "switching"}
        self.normalization = None
        self.observation_spec = ObservationSpec.state(3)
        self.decodes = 0

    def decode(self, obs, noise):
        o, w = check_decode_inputs(self, obs, noise)
        self.decodes += len(w)
        first = (o[:, :1] > 0).float()
        out = first * (w @ self.M1.T) + (1 - first) * (w @ self.M2.T)
        return out.view(-1, H, A)

    def sample(self, obs, generator=None):
        return self.decode(obs, torch.randn(batch_size(obs), D, generator=generator))


def states(n, sign, seed=0):
    s = np.random.default_rng(seed).uniform(0.2, 1.0, (n, 3)).astype(np.float32)
    s[:, 0] *= sign
    return s
