"""A remote frozen policy as a :class:`~pss.generators.base.Generator`: the caller supplies the
noise, so PSS steers a policy served elsewhere (``pss serve``, or an openpi server whose policy
takes ``"noise"``) exactly like a local base."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from pss.errors import PSSError
from pss.generators.base import check_decode_inputs
from pss.robot.client import MAX_BYTES, PolicyClient


class RemoteGenerator:
    """``decode(obs [B, obs_dim], noise [B, D]) -> chunk [B, H, A]`` through a
    :class:`PolicyClient`; dims come from the server's metadata, checked against ``expect``."""

    family = "remote"

    def __init__(
        self,
        url: str,
        expect: dict[str, Any] | None = None,
        timeout_s: float = 2.0,
        connect_timeout_s: float = 10.0,
        max_bytes: int = MAX_BYTES,
    ) -> None:
        self.client = PolicyClient(url, expect, timeout_s, connect_timeout_s, max_bytes)
        meta = {**(expect or {}), **self.client.meta}  # what the server does not announce
        missing = [k for k in ("obs_dim", "noise_dim", "horizon", "action_dim") if k not in meta]
        if missing:
            raise PSSError(
                f"policy server at {url} does not announce {missing}; pass them in expect "
                "(pss robot takes them from the local base)"
            )
        self.url = url
        self.obs_dim, self.noise_dim = int(meta["obs_dim"]), int(meta["noise_dim"])
        self.horizon, self.action_dim = int(meta["horizon"]), int(meta["action_dim"])
        self.device = torch.device("cpu")
        self.metadata = {"checkpoint_hash": meta.get("checkpoint_hash", ""), "server": url}
        self.normalization = None

    @property
    def meta(self) -> dict[str, Any]:
        return self.client.meta

    @property
    def last_timing(self) -> dict[str, float]:
        return self.client.last_timing

    def health(self) -> dict:
        return self.client.health()

    def decode(self, obs, noise) -> torch.Tensor:
        o, w = check_decode_inputs(self, obs, noise)
        return torch.from_numpy(self.client.infer(o.cpu().numpy(), w.cpu().numpy()))

    def sample(self, obs, generator: torch.Generator | None = None) -> torch.Tensor:
        o = torch.as_tensor(np.asarray(obs, np.float32))
        return self.decode(o, torch.randn(o.shape[0], self.noise_dim, generator=generator))

    def close(self) -> None:
        self.client.close()
