"""Soft Actor-Critic (Haarnoja et al. 2018) as the paper uses it (Eq. sac-target):

    y   = r + gamma (1 - d) [ min_i Q_targ_i(s', a') - alpha log pi(a' | s') ],  a' ~ pi(.|s')
    J_Q = sum_i E (Q_i(s, a) - y)^2
    J_pi = E_{a ~ pi} [ alpha log pi(a | s) - min_i Q_i(s, a) ]
    J_alpha = E [ -log(alpha) (log pi(a | s) + target_entropy) ]

Squashed Gaussian actor scaled to the latent bound, with log pi (and so the entropy, its target
and the temperature loss) measured in the unit box [-1, 1]^a before the rescale, as SB3/DSRL do,
so one target entropy means the same per-coordinate pressure at every action width; twin critics stacked into one ensemble with
a min target, automatic temperature, Polyak averaging with tau. The algorithm never steps an
environment: :meth:`SAC.act` and :meth:`SAC.update`. ``update`` takes a stack of ``U`` batches
and performs U gradient steps in one call (the many updates per transition of the paper).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor

from pss.errors import PSSError
from pss.rl.networks import EnsembleCritic, SquashedGaussianActor
from pss.rl.replay import Batch


@dataclass(frozen=True)
class SACConfig:
    """SAC hyper-parameters. Defaults: the paper's (lr, tau, batch, gamma) and DSRL's (networks
    3 x 2048 with LayerNorm + Tanh, initial temperature 1, target entropy 0)."""

    hidden: tuple[int, ...] = (2048, 2048, 2048)
    """Hidden widths of actor and critics."""
    activation: str = "Tanh"
    layernorm: bool = True
    n_critics: int = 2
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    """Discount, applied once per generator query."""
    tau: float = 0.005
    batch_size: int = 256
    init_temperature: float = 1.0
    target_entropy: float | None = 0.0
    """Target of -E log pi in the unit box [-1, 1]^a (nats per query; None means -(action dims))."""
    backup_entropy: bool = True
    """Include -alpha log pi(a'|s') in the critic target (standard SAC)."""
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    init_log_std: float = 0.0
    """Initial log std of the actor's Gaussian (0: unit std, the prior's spread before squashing)."""

    def to_dict(self) -> dict:
        return asdict(self)


def _adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where this torch build has it (measured ~25 % faster on CPU)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


class SAC:
    """``act(obs [B, o]) -> [B, a]`` in ``[-bound, bound]``; ``update(batch [U, B]) -> metrics``."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        bound: float,
        cfg: SACConfig = SACConfig(),
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        if cfg.n_critics < 1:
            raise PSSError(f"field 'n_critics' must be >= 1, got {cfg.n_critics}")
        self.cfg, self.device = cfg, torch.device(device)
        self.obs_dim, self.act_dim, self.bound = obs_dim, act_dim, float(bound)
        torch.manual_seed(seed)
        self.actor = SquashedGaussianActor(
            obs_dim,
            act_dim,
            cfg.hidden,
            bound,
            cfg.activation,
            cfg.layernorm,
            (cfg.log_std_min, cfg.log_std_max),
            cfg.init_log_std,
        ).to(self.device)
        self.critic = EnsembleCritic(
            obs_dim, act_dim, cfg.hidden, cfg.n_critics, cfg.activation, cfg.layernorm
        ).to(self.device)
        self.critic_target = EnsembleCritic(
            obs_dim, act_dim, cfg.hidden, cfg.n_critics, cfg.activation, cfg.layernorm
        ).to(self.device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.log_alpha = torch.tensor(
            math.log(cfg.init_temperature), device=self.device, requires_grad=True
        )
        self.target_entropy = float(-act_dim if cfg.target_entropy is None else cfg.target_entropy)
        self.actor_opt = _adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
        self.rng = torch.Generator(device=self.device).manual_seed(seed + 1)
        self.updates = 0

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    # acting -----------------------------------------------------------------------------------
    @torch.no_grad()
    def act(
        self,
        obs: np.ndarray | Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        a, _ = self.actor.sample(o, deterministic, generator or self.rng)
        return a.cpu().numpy()

    @torch.no_grad()
    def entropy_estimate(self, obs: Tensor, samples: int = 8) -> float:
        """Monte-Carlo ``-E log pi`` at ``obs`` (nats per query, unit box)."""
        o = obs.repeat(samples, 1)
        _, logp = self.actor.sample(o, generator=self.rng)
        return float(-logp.mean())

    # learning ---------------------------------------------------------------------------------
    def update(self, batches: Batch) -> dict[str, float]:
        """U gradient steps on ``batches`` (tensors ``[U, B, ...]``); returns mean metrics."""
        if batches.obs.ndim == 2:
            batches = Batch(
                *(
                    x.unsqueeze(0)
                    for x in (
                        batches.obs,
                        batches.action,
                        batches.reward,
                        batches.next_obs,
                        batches.done,
                    )
                )
            )
        sums: dict[str, float] = {}
        n = batches.obs.shape[0]
        for u in range(n):
            m = self._update_one(batches[u])
            for k, v in m.items():
                sums[k] = sums.get(k, 0.0) + v
        return {k: v / n for k, v in sums.items()}

    def _update_one(self, b: Batch) -> dict[str, float]:
        cfg = self.cfg
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            a2, logp2 = self.actor.sample(b.next_obs, generator=self.rng)
            q_next = self.critic_target(b.next_obs, a2).min(0).values
            if cfg.backup_entropy:
                q_next = q_next - alpha * logp2
            y = b.reward + cfg.gamma * (1.0 - b.done) * q_next
        q = self.critic(b.obs, b.action)
        critic_loss = ((q - y) ** 2).mean(-1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        self.critic.requires_grad_(False)
        a, logp = self.actor.sample(b.obs, generator=self.rng)
        q_pi = self.critic(b.obs, a).min(0).values
        actor_loss = (alpha * logp - q_pi).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.critic.requires_grad_(True)

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()

        with torch.no_grad():
            tgt = list(self.critic_target.parameters())
            torch._foreach_lerp_(tgt, list(self.critic.parameters()), cfg.tau)
        self.updates += 1
        return {
            "critic_loss": float(critic_loss.detach()),
            "actor_loss": float(actor_loss.detach()),
            "alpha": float(alpha),
            "entropy": float(-logp.detach().mean()),
            "q": float(q.detach().mean()),
            "target_q": float(y.mean()),
        }

    # checkpointing ----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "rng": self.rng.get_state(),
            "updates": self.updates,
            "config": self.cfg.to_dict(),
            "dims": (self.obs_dim, self.act_dim, self.bound),
        }

    def load_state_dict(self, st: dict) -> None:
        st = copy.deepcopy(st)  # optimizers keep references to the tensors they are given
        if tuple(st["dims"]) != (self.obs_dim, self.act_dim, self.bound):
            raise PSSError(
                f"SAC checkpoint is for (obs, action, bound) {tuple(st['dims'])}, "
                f"not {(self.obs_dim, self.act_dim, self.bound)}"
            )
        self.actor.load_state_dict(st["actor"])
        self.critic.load_state_dict(st["critic"])
        self.critic_target.load_state_dict(st["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(st["log_alpha"])
        self.actor_opt.load_state_dict(st["actor_opt"])
        self.critic_opt.load_state_dict(st["critic_opt"])
        self.alpha_opt.load_state_dict(st["alpha_opt"])
        self.rng.set_state(st["rng"])
        self.updates = int(st["updates"])
