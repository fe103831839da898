"""The robot training session on a simulated robot and a virtual clock: phase order, synchronous
queries, reset-time learning behind a barrier, atomic weight swaps, and every fault ending in
HOLD or a clean resume with no corrupted transition."""

import json
import time

import numpy as np
import pytest
import torch

from pss.cli import main
from pss.learning.learner import Learner
from pss.robot.args import RobotTrainArgs
from pss.robot.commands import build_training_session
from pss.robot.state_machine import SessionFault

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


def args(tmp_path, **kw):
    base = dict(
        sim="fetch-pick-place",
        virtual_clock=True,
        episodes=4,
        hidden=(32, 32),
        warmup_blocks=10,
        run_dir=tmp_path / "s",
        max_waypoints=24,
        reset_s=5.0,
        reset_jitter_s=1.0,
    )
    base.update(kw)
    return RobotTrainArgs(**base)


def phases(run_dir):
    return [json.loads(x) for x in open(run_dir / "session.jsonl") if '"phase"' in x]


def test_virtual_clock_session_of_the_cli_finishes_in_seconds(tmp_path, capsys):
    t0 = time.time()
    rc = main(
        [
            "robot",
            "train",
            "--sim",
            "fetch-pick-place",
            "--virtual-clock",
            "--episodes",
            "20",
            "--hidden",
            "32",
            "32",
            "--run-dir",
            str(tmp_path / "cli"),
            "--warmup-blocks",
            "40",
        ]
    )
    assert rc == 0
    ev = phases(tmp_path / "cli")
    labels = [e for e in ev if e["phase"] == "LABEL"]
    assert len(labels) == 20
    # 20 resets of ~15 s each went by on the virtual clock, far more than the real time taken
    assert ev[-1]["t"] > 20 * 15 * 0.8 and ev[-1]["t"] > 2 * (time.time() - t0)


def test_phases_come_in_the_papers_order_and_blocks_take_their_time(tmp_path):
    s = build_training_session(args(tmp_path))
    executed = []  # the noise w of every query, as the policy received it
    real_query = s.policy.query

    def spy(state, w):
        executed.append(w.clone())
        return real_query(state, w)

    s.policy.query = spy
    s.run()
    ev = phases(tmp_path / "s")
    order = [e["phase"] for e in ev if e["phase"] not in ("OBSERVE", "STALE_OBS")]
    # per episode: RESET_START RESET UPDATE READY (INFER EXECUTE)+ LABEL
    i = 0
    for _ in range(4):
        assert order[i : i + 4] == ["RESET_START", "RESET", "UPDATE", "READY"], order[i : i + 6]
        i += 4
        n = 0
        while order[i] == "INFER":
            assert order[i + 1] == "EXECUTE"
            i += 2
            n += 1
        assert order[i] == "LABEL" and n >= 1
        i += 1
    assert order[i:] == ["FINAL_UPDATE", "DONE"]
    for e in ev:
        if e["phase"] == "INFER":  # the robot stands still for the model's latency
            assert 0.25 <= e["dt"] <= 0.35 and e["dt"] == pytest.approx(e["latency_s"])
        if e["phase"] == "EXECUTE":  # up to 5 waypoints of 200 ms, then 500 ms of settling
            assert e["motion_s"] == pytest.approx(0.2 * e["waypoints"]) and e[
                "settle_s"
            ] == pytest.approx(0.5)
    # one replay entry per completed block, storing the z that executed: w = V_k z + V_perp eps,
    # so V_k^T w gives back the stored z
    stored = sum(e["stored"] for e in ev if e["phase"] == "LABEL")
    assert (
        len(s.learner.replay)
        == stored
        == sum(1 for e in ev if e["phase"] == "INFER")
        == len(executed)
    )
    Vk = torch.as_tensor(s.learner.latent.basis.Vk, dtype=torch.float32)
    z = torch.stack(executed) @ Vk
    torch.testing.assert_close(s.learner.replay.action[:stored], z, atol=1e-5, rtol=0)
    # rewards: -1 per waypoint, +1 per waypoint of a success's last block; done only there
    rb, i = s.learner.replay, 0
    for lab in (e for e in ev if e["phase"] == "LABEL"):
        n = lab["blocks"]
        r, d = rb.reward[i : i + n].tolist(), rb.done[i : i + n].tolist()
        assert all(x == -5.0 for x in r[:-1]) and d[:-1] == [0.0] * (n - 1)  # five waypoints
        if lab["outcome"] == "success":
            assert r[-1] == 0.0 and d[-1] == 1.0
        else:  # the 24-waypoint time limit: a truncation, not a terminal; 24 = 4 x 5 + 4
            assert lab["truncated"] and n == 5 and r[-1] == -4.0 and d[-1] == 0.0
        i += n


def test_reset_time_learning_swaps_the_updated_actor_in_at_ready(tmp_path, monkeypatch):
    after_update = []
    real = Learner.update

    def spy(self, *a, **k):
        n = real(self, *a, **k)
        after_update.append((n, {k: v.clone() for k, v in self.sac.actor.state_dict().items()}))
        return n

    monkeypatch.setattr(Learner, "update", spy)
    s = build_training_session(args(tmp_path, episodes=5, warmup_blocks=5))
    acting = []
    orig_episode = s._episode

    def episode():
        acting.append(({k: v.clone() for k, v in s.acting.state_dict().items()}, len(after_update)))
        return orig_episode()

    s._episode = episode
    s.run()
    ups = [e for e in phases(tmp_path / "s") if e["phase"] == "UPDATE"]
    assert sum(e["updates"] for e in ups) > 0 and all(e["owed_after"] == 0 for e in ups)
    # each episode acts with exactly the actor the UPDATE before it produced, never a mix
    for weights, n_updates_done in acting:
        _, latest = after_update[n_updates_done - 1]
        for k in latest:
            torch.testing.assert_close(weights[k], latest[k], atol=0, rtol=0)
    changed = [
        i
        for i in range(1, len(acting))
        if any(not torch.equal(acting[i][0][k], acting[i - 1][0][k]) for k in acting[i][0])
    ]
    assert changed  # and the actor did change between episodes
    # no added wait: the reset (5 +/- 1 s) outlasts the small updates
    assert all(e["barrier_wait_s"] == 0.0 for e in ups)


def _replay_rows(learner):
    n = len(learner.replay)
    return torch.cat(
        [
            learner.replay.obs["state"][:n],
            learner.replay.action[:n],
            learner.replay.reward[:n, None],
        ],
        1,
    )


def test_a_learner_that_raises_ends_in_hold(tmp_path, monkeypatch):
    s = build_training_session(args(tmp_path, episodes=3, warmup_blocks=0))
    calls = {"n": 0}
    real = Learner.update

    def boom(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("CUDA error: an illegal memory access")
        return real(self, *a, **k)

    monkeypatch.setattr(Learner, "update", boom)
    with pytest.raises(SessionFault, match="learner raised RuntimeError: CUDA error"):
        s.run()
    ev = phases(tmp_path / "s")
    assert ev[-1]["phase"] == "HOLD" and s.robot.is_stationary()
    labelled = sum(e["stored"] for e in ev if e["phase"] == "LABEL")
    assert len(s.learner.replay) == labelled  # only labelled episodes, nothing half-written


def test_a_learner_slower_than_the_barrier_holds_the_robot(tmp_path):
    # on a virtual clock "slower" is the cost model's: 1 s a step, past a 0.3 s barrier
    s = build_training_session(
        args(tmp_path, episodes=3, warmup_blocks=0, barrier_timeout_s=0.3, update_cost_s=1.0)
    )
    with pytest.raises(SessionFault, match="did not finish within the 0.3 s barrier timeout"):
        s.run()
    ev = phases(tmp_path / "s")
    assert ev[-1]["phase"] == "HOLD" and [e["phase"] for e in ev].count("READY") == 1


def test_on_a_real_clock_a_learner_slower_than_the_barrier_holds_the_robot(tmp_path, monkeypatch):
    s = build_training_session(
        args(
            tmp_path,
            episodes=3,
            warmup_blocks=0,
            barrier_timeout_s=0.3,
            virtual_clock=False,
            reset_s=0.05,
            reset_jitter_s=0.0,
            waypoint_s=0.005,
            settle_s=0.0,
            latency_s=0.0,
            latency_jitter_s=0.0,
        )
    )
    real = Learner.update

    def slow(self, *a, **k):
        if self.owed:
            time.sleep(1.0)
        return real(self, *a, **k)

    monkeypatch.setattr(Learner, "update", slow)
    t0 = time.time()
    with pytest.raises(SessionFault, match="did not finish within the 0.3 s barrier timeout"):
        s.run()
    assert time.time() - t0 < 30
    ev = phases(tmp_path / "s")
    assert ev[-1]["phase"] == "HOLD" and [e["phase"] for e in ev].count("READY") == 1


def test_a_dying_policy_mid_episode_holds_and_keeps_the_replay_clean(tmp_path):
    s = build_training_session(args(tmp_path, episodes=4, die_at_query=9))
    with pytest.raises(
        SessionFault, match="inference failed: the policy stopped answering at query 9"
    ):
        s.run()
    ev = phases(tmp_path / "s")
    assert ev[-1]["phase"] == "HOLD"
    labelled = sum(e["stored"] for e in ev if e["phase"] == "LABEL")
    assert len(s.learner.replay) == labelled < 9  # the interrupted episode's blocks are not stored


def test_stale_observations_are_asked_again_then_hold(tmp_path):
    s = build_training_session(args(tmp_path, episodes=2, obs_dropout=0.3))
    s.run()  # dropped observations come back stale and are asked for again
    ev = phases(tmp_path / "s")
    assert any(e["phase"] == "STALE_OBS" for e in ev)
    seqs = [e["obs_seq"] for e in ev if e["phase"] == "INFER"]
    nxt = [e["obs_seq"] for e in ev if e["phase"] == "OBSERVE"]
    assert all(b > a for a, b in zip(seqs, nxt, strict=False))  # every s' is a new measurement
    dead = build_training_session(
        args(tmp_path, episodes=2, obs_dropout=1.0, run_dir=tmp_path / "d")
    )
    with pytest.raises(SessionFault, match="no fresh observation after 3 retries"):
        dead.run()


def test_an_abort_during_execute_leaves_nothing_in_replay(tmp_path):
    s = build_training_session(args(tmp_path, episodes=3, abort=(1,)))
    s.run()
    ev = phases(tmp_path / "s")
    labels = [e for e in ev if e["phase"] == "LABEL"]
    assert [e["outcome"] for e in labels].count("abort") == 1
    aborted = next(e for e in labels if e["outcome"] == "abort")
    assert aborted["blocks"] >= 1 and aborted["stored"] == 0
    assert len(s.learner.replay) == sum(e["stored"] for e in labels)
    assert s.episode == 3 and s.attempt == 4  # the aborted attempt was replaced


def test_a_kill_during_update_resumes_cleanly(tmp_path, monkeypatch):
    a = args(tmp_path, episodes=5, warmup_blocks=0)
    s = build_training_session(a)
    real = Learner.update
    calls = {"n": 0}

    def killed(self, *x, **k):
        calls["n"] += 1
        if calls["n"] == 4 and self.owed:
            raise KeyboardInterrupt  # the process dies inside UPDATE
        return real(self, *x, **k)

    monkeypatch.setattr(Learner, "update", killed)
    with pytest.raises(KeyboardInterrupt):
        s.run()
    done = s.episode
    rows = _replay_rows(s.learner).clone()
    monkeypatch.setattr(Learner, "update", real)
    r = build_training_session(a)
    res = r.run()
    assert res["episodes"] == 5
    ev = phases(tmp_path / "s")
    resume = next(e for e in ev if e["phase"] == "RESUME")
    assert resume["from_episode"] == done and resume["owed_updates"] > 0
    # the replay continues the killed session's: the same first rows, then the new episodes
    after = _replay_rows(r.learner)
    torch.testing.assert_close(after[: len(rows)], rows, atol=0, rtol=0)
    assert len(r.learner.replay) == sum(
        e["stored"] for e in ev if e["phase"] == "LABEL" and e["episode"] >= 0
    )


def test_robomimic_lift_runs_on_the_simulated_robot(tmp_path):
    pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
    from tests.experiments.test_runner import _tiny_checkpoint

    ck, basis = _tiny_checkpoint(tmp_path, "robomimic-lift", "diffusion")
    s = build_training_session(
        args(
            tmp_path,
            sim="robomimic-lift",
            checkpoint=ck,
            episodes=2,
            max_waypoints=12,
            preset="diffusion-lift-pss-cpu",
            waypoints_per_block=4,  # the tiny base's chunks hold 4
        )
    )
    res = s.run()
    assert res["episodes"] == 2 and len(s.learner.replay) == 2 * 3  # 12 waypoints = 3 blocks of 4
    assert s.robot.spec.obs_dim == 19 and np.all(np.abs(s.learner.replay.action[:6].numpy()) <= 1.5)


def test_a_session_stores_the_runners_reward_formula_with_the_presets_scale(tmp_path, monkeypatch):
    """One reward formula for both loops: a block's stored reward is
    reward_scale * (raw + reward_offset * waypoints), raw = the waypoints of a success's last
    block, 0 otherwise -- what the runner's formula gives for the same raw rewards. The first
    episode is labelled a success at its 12th waypoint, in a last block of 2, so both branches
    are checked and raw counts the block's own waypoints."""
    import dataclasses

    from pss.learning import presets
    from pss.learning.rewards import shaped_reward
    from pss.robot.interface import Outcome
    from pss.robot.sim_robot import SimOperator

    scaled = dataclasses.replace(
        presets.fetch_preset("diffusion", "pss"), reward_scale=0.5, reward_offset=-0.25
    )
    monkeypatch.setitem(presets.PRESETS, "scaled-fetch", ("test", lambda: scaled))
    real_label = SimOperator.label

    def label(self, robot, episode, waypoints):
        if episode == 0 and waypoints >= 12:  # 5 + 5 + the 2 the 12-waypoint limit leaves
            return Outcome.SUCCESS
        return real_label(self, robot, episode, waypoints)

    monkeypatch.setattr(SimOperator, "label", label)
    s = build_training_session(args(tmp_path, preset="scaled-fetch", episodes=3, max_waypoints=12))
    s.run()
    ev = phases(tmp_path / "s")
    executed = [e["waypoints"] for e in ev if e["phase"] == "EXECUTE"]
    rb, i = s.learner.replay, 0
    labels = [e for e in ev if e["phase"] == "LABEL"]
    assert labels[0]["outcome"] == "success"
    for lab in labels:
        for j in range(lab["blocks"]):
            n = executed[i + j]
            raw = float(n) if (j == lab["blocks"] - 1 and lab["outcome"] == "success") else 0.0
            # the runner's formula, and the same written out: 0.5 * (raw - 0.25 n)
            assert float(rb.reward[i + j]) == pytest.approx(float(shaped_reward(scaled, raw, n)))
            assert float(rb.reward[i + j]) == pytest.approx(0.5 * (raw - 0.25 * n))
        i += lab["blocks"]
    assert i == len(rb)
    first_last = labels[0]["blocks"] - 1
    assert executed[first_last] == 2 and float(rb.reward[first_last]) == pytest.approx(
        0.5 * 0.75 * 2
    )
