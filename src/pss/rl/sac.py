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
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from pss.errors import PSSError
from pss.observation import ObservationSpec
from pss.rl.encoders import (
    ImageEncoderConfig,
    ObservationEncoder,
    ObsTensor,
    map_obs,
    random_shift,
    to_tensors,
)
from pss.rl.networks import EnsembleCritic, SquashedGaussianActor
from pss.rl.replay import Batch
from pss.utils.common import derive_seed
from pss.utils.fields import ranged


@dataclass(frozen=True)
class SACConfig:
    """SAC hyper-parameters. Defaults: the paper's (lr, tau, batch, gamma) and DSRL's (networks
    3 x 2048 with LayerNorm + Tanh, initial temperature 1, target entropy 0)."""

    hidden: tuple[ranged(int, ge=1), ...] = (2048, 2048, 2048)
    """Hidden widths of actor and critics."""
    activation: str = "Tanh"
    layernorm: bool = True
    n_critics: ranged(int, ge=1) = 2
    actor_lr: ranged(float, gt=0) = 3e-4
    critic_lr: ranged(float, gt=0) = 3e-4
    alpha_lr: ranged(float, ge=0) = 3e-4
    gamma: ranged(float, gt=0, le=1) = 0.99
    """Discount, applied once per generator query."""
    tau: ranged(float, gt=0, le=1) = 0.005
    batch_size: ranged(int, ge=1) = 256
    init_temperature: ranged(float, gt=0) = 1.0
    target_entropy: float | None = 0.0
    """Target of -E log pi in the unit box [-1, 1]^a (nats per query; None means -(action dims),
    or target_entropy_per_dim x (action dims) when that is given)."""
    target_entropy_per_dim: float | None = None
    """Target entropy per action dimension (nats; the target is this x k for PSS, x D for the full
    latent). Give it with target_entropy None: one of the two states the target."""
    backup_entropy: bool = True
    """Include -alpha log pi(a'|s') in the critic target (standard SAC)."""
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    init_log_std: float = 0.0
    """Initial log std of the actor's Gaussian (0: unit std, the prior's spread before squashing)."""
    image: ImageEncoderConfig = field(default_factory=ImageEncoderConfig)
    """The pixel encoder, for observations with image features (pss.rl.encoders)."""
    compile: Literal["auto", "on", "off"] = "auto"
    """torch.compile the gradient step (with CUDA-graph capture on a GPU). auto: on for CUDA,
    off on the CPU, where it measured no faster (benchmarks/sac.py)."""

    def to_dict(self) -> dict:
        return asdict(self)

    def validate(self) -> None:
        """One :class:`PSSError` line for the first field outside its range."""
        checks = [
            (
                "hidden",
                len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
                "one or more widths >= 1",
            ),
            ("n_critics", self.n_critics >= 1, "an integer >= 1"),
            ("batch_size", self.batch_size >= 1, "an integer >= 1"),
            ("actor_lr", self.actor_lr > 0, "a positive number"),
            ("critic_lr", self.critic_lr > 0, "a positive number"),
            ("alpha_lr", self.alpha_lr >= 0, "a number >= 0"),
            ("gamma", 0 < self.gamma <= 1, "a number in (0, 1]"),
            ("tau", 0 < self.tau <= 1, "a number in (0, 1]"),
            ("init_temperature", self.init_temperature > 0, "a positive number"),
            ("log_std_min", self.log_std_min < self.log_std_max, "below log_std_max"),
            (
                "target_entropy_per_dim",
                self.target_entropy_per_dim is None or self.target_entropy is None,
                "None when sac.target_entropy is given (one of the two states the target: add "
                "--sac.target-entropy-per-dim None for a total, or --sac.target-entropy None "
                "for the per-dimension one)",
            ),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise PSSError(
                    f"field 'sac.{name}' must be {expected}, got {getattr(self, name)!r}"
                )


def target_entropy_for(cfg: SACConfig, act_dim: int) -> float:
    """The temperature's target (nats per query) for an actor of ``act_dim`` outputs: the total
    given, or the per-dimension one times ``act_dim``, or -act_dim (SB3's "auto") when neither."""
    if cfg.target_entropy is not None:
        return float(cfg.target_entropy)
    if cfg.target_entropy_per_dim is not None:
        return float(cfg.target_entropy_per_dim) * act_dim
    return float(-act_dim)


def _adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where this torch build has it (measured ~25 % faster on CPU)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


def make_actor(
    obs_spec: ObservationSpec,
    act_dim: int,
    bound: float,
    cfg: SACConfig,
    encoder: ObservationEncoder | None = None,
) -> SquashedGaussianActor:
    """The squashed Gaussian actor of ``cfg`` (observations following ``obs_spec``, ``[B, ...]``
    per feature, -> action ``[B, act_dim]`` in ``[-bound, bound]``); what a trained actor's
    weights are loaded into (an image encoder included). ``encoder``: one to share (SAC's
    critic's, read detached)."""
    if encoder is None:
        encoder = ObservationEncoder(obs_spec, cfg.image)
    return SquashedGaussianActor(
        obs_spec,
        act_dim,
        cfg.hidden,
        bound,
        cfg.activation,
        cfg.layernorm,
        (cfg.log_std_min, cfg.log_std_max),
        cfg.init_log_std,
        encoder,
    )


class SAC:
    """``act(obs) -> [B, a]`` in ``[-bound, bound]``; ``update(batch [U, B]) -> metrics``.

    Observations follow ``obs_spec`` (pss.observation): a dict of ``[B, *shape]`` arrays, or one
    ``[B, n]`` array for a one-feature spec."""

    def __init__(
        self,
        obs_spec: ObservationSpec,
        act_dim: int,
        bound: float,
        cfg: SACConfig = SACConfig(),
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        cfg.validate()
        self.cfg, self.device = cfg, torch.device(device)
        if not isinstance(obs_spec, ObservationSpec):
            raise PSSError(
                f"SAC takes an ObservationSpec, got {type(obs_spec).__name__} "
                "(a flat state of width n is ObservationSpec.state(n))"
            )
        self.obs_spec, self.act_dim, self.bound = obs_spec, act_dim, float(bound)
        # the networks' initial weights come from the run's seed without touching the global
        # stream: initialized on the CPU inside a forked RNG, then moved to the device
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(derive_seed(seed, "sac-init"))
            # image features: the critic's encoder learns from its loss; the actor reads the
            # same modules detached; the target critic takes the online encoder's features of
            # s' (DrQ-v2), so it has none of its own. Vector-only specs: no encoder weights.
            self.encoder = ObservationEncoder(obs_spec, cfg.image)
            actor_encoder = ObservationEncoder(obs_spec, cfg.image, detach_images=True)
            actor_encoder.share_images_of(self.encoder)
            self.actor = make_actor(obs_spec, act_dim, bound, cfg, actor_encoder)
            self.critic = EnsembleCritic(
                obs_spec,
                act_dim,
                cfg.hidden,
                cfg.n_critics,
                cfg.activation,
                cfg.layernorm,
                self.encoder,
            )
            features = ObservationSpec.state(self.encoder.out_dim)  # what the target reads
            self.critic_target = EnsembleCritic(
                features, act_dim, cfg.hidden, cfg.n_critics, cfg.activation, cfg.layernorm
            )
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.critic_target.to(self.device)
        self.critic_target.net.load_state_dict(self.critic.net.state_dict())
        self.critic_target.requires_grad_(False)
        self.log_alpha = torch.tensor(
            math.log(cfg.init_temperature), device=self.device, requires_grad=True
        )
        self.target_entropy = target_entropy_for(cfg, act_dim)
        self.actor_opt = _adam(self.actor.trunk.parameters(), cfg.actor_lr)
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr)
        self.alpha_opt = _adam([self.log_alpha], cfg.alpha_lr)
        self.rng = torch.Generator(device=self.device).manual_seed(derive_seed(seed, "sac"))
        self.updates = 0
        self._critic_params = list(self.critic.parameters())  # the image encoder's included
        self._critic_named = list(self.critic.named_parameters())
        self._actor_params = list(self.actor.trunk.parameters())  # not the shared encoder
        self._head_params = list(self.critic.net.parameters())  # what the target averages
        self._target_params = list(self.critic_target.net.parameters())
        self.images = obs_spec.image_features
        self._compiled = None

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    # acting -----------------------------------------------------------------------------------
    @torch.no_grad()
    def act(
        self,
        obs: np.ndarray | Tensor | Mapping,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        o = to_tensors(self.obs_spec, obs, self.device)
        a, _ = self.actor.sample(o, deterministic, generator or self.rng)
        return a.cpu().numpy()

    @torch.no_grad()
    def entropy_estimate(self, obs: ObsTensor, samples: int = 8) -> float:
        """Monte-Carlo ``-E log pi`` at ``obs`` (nats per query, unit box)."""
        o = map_obs(obs, lambda x: x.repeat(samples, *([1] * (x.ndim - 1))))
        _, logp = self.actor.sample(o, generator=self.rng)
        return float(-logp.mean())

    # learning ---------------------------------------------------------------------------------
    METRICS = (
        "critic_loss",
        "actor_loss",
        "alpha",
        "entropy",
        "q",
        "target_q",
        # diagnostics of a collapse (docs/robomimic.md): they read the step, never change it
        "target_q_spread",
        "near_bound",
        "mean_near_bound",
        "std",
        "critic_grad_norm",
        "actor_grad_norm",
    )
    NEAR_BOUND = 0.95
    """A unit-box action coordinate with ``|x| > 0.95`` counts as at the bound (within 5 %)."""

    @property
    def compiled(self) -> bool:
        c = self.cfg.compile
        return c == "on" or (c == "auto" and self.device.type == "cuda")

    def update(self, batches: Batch) -> dict[str, float]:
        """U gradient steps on ``batches`` (tensors ``[U, B, ...]``); returns mean metrics.

        No host synchronisation inside the call: the actor noise of all U steps is drawn in one
        ``randn``, metrics accumulate on the device, and they are read back once at the end.
        """
        if batches.action.ndim == 2:
            batches = batches.map(lambda x: x.unsqueeze(0))
        n, b = batches.action.shape[:2]
        eps = torch.randn((n, 2, b, self.act_dim), generator=self.rng, device=self.device)
        pad = self.cfg.image.shift_pad
        if self.images and pad:  # DrQ-v2's random shift, drawn for all U steps at once
            shifts = torch.randint(
                0, 2 * pad + 1, (n, 2, len(self.images), b, 2), generator=self.rng,
                device=self.device,
            )  # fmt: skip
        step = self._compiled_step() if self.compiled else self._step
        total = torch.zeros(len(self.METRICS), device=self.device)
        for u in range(n):
            one = batches[u]
            obs, next_obs = one.obs, one.next_obs
            if self.images and pad:
                obs, next_obs = (
                    self._shifted(obs, shifts[u, 0]),
                    self._shifted(next_obs, shifts[u, 1]),
                )
            total += step(obs, one.action, one.reward, next_obs, one.done, eps[u, 0], eps[u, 1])
        self.updates += n
        return dict(zip(self.METRICS, (total / n).tolist(), strict=True))

    def _shifted(self, obs: ObsTensor, shifts: Tensor) -> ObsTensor:
        """``obs`` with each image feature ``i`` randomly shifted by ``shifts[i] [B, 2]``."""
        pad = self.cfg.image.shift_pad
        return {
            **obs,
            **{m: random_shift(obs[m], pad, shifts[i]) for i, m in enumerate(self.images)},
        }

    def _compiled_step(self):
        if self._compiled is None:
            mode = "reduce-overhead" if self.device.type == "cuda" else None  # CUDA graphs
            self._compiled = torch.compile(self._step, mode=mode, fullgraph=False)
        return self._compiled

    def _step(
        self,
        obs: ObsTensor,
        action: Tensor,
        reward: Tensor,
        next_obs: ObsTensor,
        done: Tensor,
        eps_next: Tensor,
        eps_cur: Tensor,
    ) -> Tensor:
        """One gradient step of critics, actor and temperature; returns :attr:`METRICS` ``[12]``.

        Besides the losses: ``target_q_spread`` is the mean gap between the largest and the
        smallest target critic at ``(s', a')``; ``near_bound`` the fraction of sampled unit-box
        action coordinates within 5 % of the bound and ``mean_near_bound`` the same for the
        Gaussian's mean (the deterministic action); ``std`` the Gaussian's mean standard
        deviation before the squash; the gradient norms are the global L2 norms of the step.
        """
        cfg = self.cfg
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            # the online encoder's features of s' (for vector features: the features themselves)
            next_feat = self.encoder(next_obs)
            a2, logp2 = self.actor.sample(next_feat, eps=eps_next, encoded=True)
            q_next_all = self.critic_target(next_feat, a2, encoded=True)
            spread = (q_next_all.max(0).values - q_next_all.min(0).values).mean()
            q_next = q_next_all.min(0).values
            if cfg.backup_entropy:
                q_next = q_next - alpha * logp2
            y = reward + cfg.gamma * (1.0 - done) * q_next
        feat = self.encoder(obs)  # image encoders: trained by the critic's loss only
        q = self.critic(feat, action, encoded=True)
        critic_loss = ((q - y) ** 2).mean(-1).sum()
        grads = torch.autograd.grad(critic_loss, self._critic_params)
        critic_norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        for p, g in zip(self._critic_params, grads, strict=True):
            p.grad = g
        self.critic_opt.step()

        # the actor's gradient flows through the critic to the action only: asking autograd for
        # the actor's parameters alone spares the critic's weight gradients (no requires_grad
        # toggles, which would break a captured graph)
        feat = feat.detach()  # the actor never moves the encoder (DrQ-v2)
        a, logp, mean, log_std = self.actor.sample_stats(feat, eps=eps_cur, encoded=True)
        frozen = {k: v.detach() for k, v in self._critic_named}  # views: no copy, no grads
        q_pi = (
            torch.func.functional_call(self.critic, frozen, (feat, a), {"encoded": True})
            .min(0)
            .values
        )
        actor_loss = (alpha * logp - q_pi).mean()
        grads = torch.autograd.grad(actor_loss, self._actor_params)
        actor_norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        for p, g in zip(self._actor_params, grads, strict=True):
            p.grad = g
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        (g,) = torch.autograd.grad(alpha_loss, [self.log_alpha])
        self.log_alpha.grad = g
        self.alpha_opt.step()

        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._head_params, cfg.tau)
            return torch.stack(
                [
                    critic_loss.detach(),
                    actor_loss.detach(),
                    alpha,
                    -logp.detach().mean(),
                    q.detach().mean(),
                    y.mean(),
                    spread,
                    ((a.detach() / self.bound).abs() > self.NEAR_BOUND).float().mean(),
                    (torch.tanh(mean.detach()).abs() > self.NEAR_BOUND).float().mean(),
                    log_std.detach().exp().mean(),
                    critic_norm,
                    actor_norm,
                ]
            )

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
            # the width of the observation's vector part, as checkpoints before specs recorded
            "dims": (self.obs_spec.vector_dim, self.act_dim, self.bound),
            "observation_spec": self.obs_spec.to_json(),
        }

    def load_state_dict(self, st: dict) -> None:
        st = copy.deepcopy(st)  # optimizers keep references to the tensors they are given
        dims = (self.obs_spec.vector_dim, self.act_dim, self.bound)
        if tuple(st["dims"]) != dims:
            raise PSSError(
                f"SAC checkpoint is for (obs, action, bound) {tuple(st['dims'])}, not {dims}"
            )
        # written before observation specs: a flat state, which the width check above covers
        saved = st.get("observation_spec")
        if saved is not None:
            spec = ObservationSpec.from_json(saved, "the SAC checkpoint's observation_spec")
            if spec != self.obs_spec:
                raise PSSError(
                    f"SAC checkpoint is for observations ({spec.describe()}), not "
                    f"({self.obs_spec.describe()})"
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
