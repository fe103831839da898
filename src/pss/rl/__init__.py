"""Soft Actor-Critic in the latent action space (z for PSS, w for full latent)."""

from pss.rl.replay import ReplayBuffer
from pss.rl.sac import SAC, SACConfig

__all__ = ["SAC", "ReplayBuffer", "SACConfig"]
