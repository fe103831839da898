"""What an RL engineer reads to explain a collapse: the critic's value on evaluation episodes
against what those episodes actually returned (docs/robomimic.md).

The update's own diagnostics (saturation at the bound, the Gaussian's spread, the twin critics'
disagreement, gradient norms) are :attr:`pss.rl.sac.SAC.METRICS`. This module adds the check that
needs whole episodes: overestimation. :class:`ValueCheck` wraps the stochastic evaluation policy;
for every query it records the min-of-twins ``Q(s_t, z_t)`` and the unit-box ``log pi(z_t|s_t)``,
and for every counted episode the stored-form (shaped) rewards ``r_t``. At the episode's end it
forms, backwards,

    G_t      = r_t + gamma G_{t+1}                                   (discounted return, G_T = 0)
    G^soft_t = r_t + gamma (G^soft_{t+1} - alpha log pi(z_{t+1}|s_{t+1}))      (the soft return)

which is what the critic's soft target (Eq. sac-target) estimates. A successful episode's
continuation is known: training episodes do not end on success and the reward stays 0 while
success holds, so from there on only the entropy bonus accrues, ``alpha H / (1 - gamma)`` with
``H`` the episode's mean ``-log pi``; that is its tail. A failed episode is cut at the time limit,
where training bootstraps from the critic itself, so its tail is unknown: its queries count in
``q`` and ``mc_return`` but not in the bias.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pss.learning.policy import SteeringPolicy
from pss.learning.rewards import RewardShaping
from pss.rl.encoders import map_obs


class ValueCheck:
    """A chunk policy (``obs [n, o] -> chunk [n, H, A]``) that records the critic's view of each
    query; pass :meth:`on_step` to :func:`pss.experiments.evaluate.evaluate` beside it, then read
    :meth:`summary`."""

    def __init__(
        self,
        policy: SteeringPolicy,
        critic: nn.Module,
        alpha: float,
        gamma: float,
        shaping: RewardShaping,
        success_tail: bool = True,
    ) -> None:
        """``alpha``: the temperature as the critic's target uses it (0 without the entropy
        backup); ``success_tail``: whether the target continues past a success (False when
        training episodes end on success, where success is terminal and has no tail)."""
        if policy.deterministic:
            raise ValueError("the value check follows the stochastic policy (log pi of a sample)")
        self.policy, self.critic = policy, critic
        self.alpha, self.gamma, self.shaping = float(alpha), float(gamma), shaping
        self.success_tail = bool(success_tail)
        self._q: dict[int, list[float]] = {}
        self._logp: dict[int, list[float]] = {}
        self._r: dict[int, list[float]] = {}
        self.episodes: list[dict[str, np.ndarray | bool]] = []
        """Finished counted episodes: ``q``, ``logp``, ``r`` (each ``[T]``) and ``success``."""

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        chunk = self.policy(obs)
        o, z, logp = self.policy.last  # type: ignore[misc]
        dev = next(self.critic.parameters()).device
        q = self.critic(map_obs(o, lambda x: x.to(dev)), z.to(dev)).min(0).values.cpu().numpy()
        for i, (qi, li) in enumerate(zip(q, logp.cpu().numpy(), strict=True)):
            self._q.setdefault(i, []).append(float(qi))
            self._logp.setdefault(i, []).append(float(li))
        return chunk

    def on_step(
        self,
        rewards: np.ndarray,
        steps: np.ndarray,
        ended: np.ndarray,
        success: np.ndarray,
        counted: np.ndarray,
    ) -> None:
        """After each vector step: store each worker's shaped reward; close ended episodes."""
        r = self.shaping(rewards, steps)
        for i in range(len(r)):
            self._r.setdefault(i, []).append(float(r[i]))
            if not ended[i]:
                continue
            if counted[i]:
                self.episodes.append(
                    {
                        "q": np.asarray(self._q[i]),
                        "logp": np.asarray(self._logp[i]),
                        "r": np.asarray(self._r[i]),
                        "success": bool(success[i]),
                    }
                )
            self._q[i], self._logp[i], self._r[i] = [], [], []

    def returns(self, ep: dict) -> tuple[np.ndarray, np.ndarray]:
        """``(G [T], G_soft [T])`` of one recorded episode (the module docstring's recursions;
        the soft return of a failed episode has no tail)."""
        r, logp = ep["r"], ep["logp"]
        T = len(r)
        g, gs = np.zeros(T), np.zeros(T)
        acc = 0.0
        for t in range(T - 1, -1, -1):
            acc = r[t] + self.gamma * acc
            g[t] = acc
        tail = self._tail(ep) if ep["success"] else 0.0
        acc = tail
        for t in range(T - 1, -1, -1):
            bonus = -self.alpha * logp[t + 1] if t + 1 < T else 0.0
            acc = r[t] + self.gamma * (acc + bonus)
            gs[t] = acc
        return g, gs

    def _tail(self, ep: dict) -> float:
        """The soft value after a success: ``alpha H / (1 - gamma)``, or 0 where success ends
        the training episode."""
        if not self.success_tail:
            return 0.0
        return self.alpha * float(-ep["logp"].mean()) / (1 - self.gamma)

    def summary(self) -> dict[str, float]:
        """``eval/q``, ``eval/mc_return`` (over every counted query), and over the queries of
        successful episodes ``eval/q_success``, ``eval/soft_return_success`` and their gap
        ``eval/q_bias_success`` (positive: the critic overestimates); ``eval/entropy_tail`` is
        the mean entropy part of a successful episode's tail. NaN where nothing was counted."""
        nan = float("nan")
        if not self.episodes:
            return {k: nan for k in _KEYS}
        q_all, g_all, q_s, gs_s, tails = [], [], [], [], []
        for ep in self.episodes:
            g, gs = self.returns(ep)
            q_all.append(ep["q"])
            g_all.append(g)
            if ep["success"]:
                q_s.append(ep["q"])
                gs_s.append(gs)
                tails.append(self._tail(ep))

        def mean(xs: list[np.ndarray]) -> float:
            return float(np.concatenate(xs).mean()) if xs else nan

        out = {
            "eval/q": mean(q_all),
            "eval/mc_return": mean(g_all),
            "eval/q_success": mean(q_s),
            "eval/soft_return_success": mean(gs_s),
            "eval/entropy_tail": float(np.mean(tails)) if tails else nan,
        }
        out["eval/q_bias_success"] = out["eval/q_success"] - out["eval/soft_return_success"]
        return out


_KEYS = (
    "eval/q",
    "eval/mc_return",
    "eval/q_success",
    "eval/soft_return_success",
    "eval/entropy_tail",
    "eval/q_bias_success",
)
