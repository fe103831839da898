"""evaluate() on scripted vector envs: exact successes, lengths and env steps, and the
per-worker quotas that keep short (successful) episodes from biasing the estimate."""

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from pss.envs.base import ChunkEnv, TaskEnv
from pss.experiments.evaluate import evaluate
from pss.tasks import TaskSpec
from pss.utils.stats import wilson_interval


class Fixed(TaskEnv):
    """Succeeds at step ``success_at`` (or never, if None) while the policy's action is
    positive (a zero or negative action never succeeds); time limit ``limit``."""

    def __init__(self, success_at, limit=12):
        super().__init__(
            TaskSpec("fixed", 1, 1, limit, "test", "none", "none"), end_on_success=True
        )
        self.success_at = success_at

    def _reset_raw(self, seed):
        self.t = 0
        return np.zeros(1)

    def _step_raw(self, action):
        self.t += 1
        return np.array(
            [self.t]
        ), self.success_at is not None and self.t >= self.success_at and action[0] > 0


def venv_of(*success_at):
    fns = [lambda s=s: ChunkEnv(Fixed(s), 4) for s in success_at]
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)


def zero_policy(obs):
    """Acts +0.5 on observations (the step count) below 100: what the policy outputs matters."""
    return np.where(np.asarray(obs)[:, None, :1] < 100, 0.5, -0.5).repeat(4, 1).astype(np.float32)


def test_exact_counts_with_a_quota_per_worker():
    # worker 0 succeeds at step 2 (one chunk per episode); worker 1 never (12 steps, 3 chunks).
    # 5 episodes -> quotas 3 and 2. "The first 5 episodes to finish" would count worker 0's quick
    # successes several times over (success 0.8 or more); the quota gives exactly 3 / 5.
    res = evaluate("fixed", zero_policy, 4, None, episodes=5, venv=venv_of(2, None), progress=False)
    assert (res.episodes, res.successes, res.success_rate) == (5, 3, 0.6)
    assert res.env_steps == 3 * 2 + 2 * 12 and res.mean_length == pytest.approx(6.0)
    assert (res.ci_low, res.ci_high) == pytest.approx(wilson_interval(3, 5))
    assert res.n_envs == 2


def test_episodes_ending_inside_a_chunk_count_only_their_steps():
    # success at step 6: the second chunk stops after 2 of its 4 actions
    res = evaluate("fixed", zero_policy, 4, None, episodes=4, venv=venv_of(6, 6), progress=False)
    assert (res.successes, res.env_steps, res.mean_length) == (4, 24, 6.0)


def test_progress_callback_sees_every_counted_episode():
    seen = []
    evaluate(
        "fixed",
        zero_policy,
        4,
        None,
        episodes=5,
        venv=venv_of(2, None),
        progress=False,
        on_episode=lambda done, total, succ: seen.append((done, total, succ)),
    )
    assert [d for d, _, _ in seen] == [1, 2, 3, 4, 5] and seen[-1] == (5, 5, 3)


def test_the_policys_actions_are_what_executes():
    res = evaluate(
        "fixed",
        lambda obs: -zero_policy(obs),
        4,
        None,
        episodes=4,
        venv=venv_of(2, 2),
        progress=False,
    )
    assert res.successes == 0 and res.env_steps == 4 * 12  # negative actions never succeed


def test_a_stop_requested_during_evaluation_ends_it_at_the_next_chunk(monkeypatch):
    """A sweep's stop signal swallowed where it landed leaves only the request: evaluation raises
    it before the next chunk, not after its remaining episodes (pss.utils.stopping)."""
    import threading

    from pss.utils import stopping

    monkeypatch.setattr(stopping, "_requested", threading.Event())
    calls = []

    def requesting_policy(obs):
        calls.append(1)
        stopping._requested.set()  # as the handler does before its raise is swallowed
        return zero_policy(obs)

    with pytest.raises(KeyboardInterrupt):
        evaluate(
            "fixed",
            requesting_policy,
            4,
            None,
            episodes=20,
            venv=venv_of(None, None),
            progress=False,
        )
    assert len(calls) == 1  # 20 never-successful episodes would take 30 chunks
