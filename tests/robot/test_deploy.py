"""Temporal aggregation in closed form, and asynchronous deployment on the virtual clock: late
points dropped, one control-step clock, no stale chunk after a reset or a spike, holds."""

import json
import math

import numpy as np
import pytest
import torch

from pss.remote.faults import PolicyFaults
from pss.robot.aggregation import TemporalAggregator, aggregation_weights
from pss.robot.clock import VirtualClock
from pss.robot.deploy import DeployConfig, VirtualWorker, prior_noise, run_deployment
from pss.robot.policy import TimedPolicy
from pss.robot.sim_robot import LatencyModel, SimOperator, SimRobot, SimRobotConfig


def test_weights_are_exp_5_cos_without_the_gripper():
    preds = np.array([[1.0, 0.0, 0.9], [0.0, 1.0, -0.9], [1.0, 1.0, 0.0]])
    newest = np.array([1.0, 0.0, -1.0])
    keep = np.array([True, True, False])  # the gripper (last) is not in the cosine
    w = aggregation_weights(preds, newest, keep)
    np.testing.assert_allclose(w, np.exp(5 * np.array([1.0, 0.0, 1 / math.sqrt(2)])))


def test_weights_favour_predictions_that_agree_with_the_newest():
    agg = TemporalAggregator(3, 0.2)
    agg.start_episode(1, 0.0)
    agg.add_chunk(np.array([[1.0, 0.0, 1.0]] * 2), t_obs=0.0, epoch=1, chunk_id=0, current_step=0)
    agg.add_chunk(np.array([[0.0, 1.0, -1.0]] * 2), t_obs=0.0, epoch=1, chunk_id=1, current_step=0)
    cmd = agg.command(1)
    e5 = math.exp(5)
    # cos with the newest [0, 1]: 0 for [1, 0] (weight e^0), 1 for itself (weight e^5)
    np.testing.assert_allclose(cmd.action, [1 / (1 + e5), e5 / (1 + e5), -1.0])
    assert cmd.ess == pytest.approx((1 + e5) ** 2 / (1 + e5**2))


def test_command_averages_motion_and_takes_the_newest_gripper():
    agg = TemporalAggregator(3, 0.2)
    agg.start_episode(1, 0.0)
    agg.add_chunk(np.array([[0.2, 0.0, 1.0]] * 3), t_obs=0.0, epoch=1, chunk_id=0, current_step=0)
    agg.add_chunk(np.array([[0.6, 0.0, -1.0]] * 3), t_obs=0.0, epoch=1, chunk_id=1, current_step=0)
    cmd = agg.command(1)
    # both predictions point the same way: cos = 1 for both, equal weights
    np.testing.assert_allclose(cmd.action, [0.4, 0.0, -1.0])
    assert cmd.n_predictions == 2 and cmd.ess == pytest.approx(2.0)


def test_late_points_are_dropped_and_fractional_times_interpolated():
    agg = TemporalAggregator(2, 0.2)
    agg.start_episode(1, 0.0)
    chunk = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    # obs at t = 0, result at 0.3 s: the next command step is 2; points 0 and 1 have passed
    r = agg.add_chunk(chunk, t_obs=0.0, epoch=1, chunk_id=0, current_step=2)
    assert (r["passed"], r["added"]) == (2, 2)
    assert agg.command(2).action[0] == pytest.approx(0.2) and agg.command(3).action[
        0
    ] == pytest.approx(0.3)
    # an observation 0.05 s after a grid time: point i lands at step i + 0.25, interpolated
    agg.start_episode(2, 0.0)
    r = agg.add_chunk(chunk, t_obs=0.05, epoch=2, chunk_id=1, current_step=0)
    assert r["added"] == 4  # steps 1, 2, 3, and 4 (step 0 is before the chunk's first point)
    assert agg.command(1).action[0] == pytest.approx(0.075)  # 3/4 of the way from 0.0 to 0.1
    assert agg.command(3).action[0] == pytest.approx(0.275)
    assert agg.command(4).action[0] == pytest.approx(0.3)  # after the last point: held, not lost


def test_chunks_from_before_a_reset_never_execute():
    agg = TemporalAggregator(2, 0.2)
    agg.start_episode(1, 0.0)
    agg.add_chunk(np.ones((4, 2)), 0.0, epoch=1, chunk_id=0, current_step=0)
    agg.start_episode(2, 10.0)  # the reset: epoch 2, the buffer emptied
    r = agg.add_chunk(np.ones((4, 2)), 10.0, epoch=1, chunk_id=1, current_step=0)
    assert r["stale_epoch"] == 1 and agg.command(0) is None and agg.dropped_epoch == 1


def _deploy(
    tmp_path, latency, episodes=5, in_flight=1, faults=PolicyFaults(), name="d", timeout_s=10.0
):
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra")
    gen = load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))
    clock = VirtualClock()
    robot = SimRobot("fetch-pick-place", gen.normalization, clock, SimRobotConfig(seed=3))
    op = SimOperator(clock, reset_s=5.0, seed=3)
    policy = TimedPolicy(gen, clock, LatencyModel(latency, 0.0), faults, timeout_s=timeout_s)
    stats = run_deployment(
        robot,
        op,
        clock,
        policy,
        prior_noise(16, 0),
        DeployConfig(episodes, in_flight),
        tmp_path / f"{name}.jsonl",
    )
    return stats.summary(), [json.loads(x) for x in open(tmp_path / f"{name}.jsonl")]


def test_at_300_ms_against_200_ms_waypoints_there_are_no_idle_gaps(tmp_path):
    s, log = _deploy(tmp_path, 0.3)
    assert s["idle_gaps"] == 0 and s["commands"] > 0
    drops = [e["n"] for e in log if e["event"] == "drop_points"]
    assert drops and set(drops) == {2}  # two points of every chunk had passed


def test_at_500_ms_the_robot_holds_between_chunks(tmp_path):
    s, _ = _deploy(tmp_path, 0.5, episodes=2)
    assert s["idle_gaps"] > 0 and s["largest_gap_steps"] == 2


def test_two_queries_in_flight_overlap_and_are_aggregated(tmp_path):
    s, _ = _deploy(tmp_path, 0.3, episodes=2, in_flight=2)
    assert s["mean_ess"] > 1.2 and s["idle_gaps"] == 0


def test_an_inference_spike_beyond_the_chunk_holds_and_drops_the_late_chunk(tmp_path):
    s, log = _deploy(tmp_path, 0.3, episodes=2, faults=PolicyFaults(stall_at=5, stall_s=1.2))
    late = [e for e in log if e["event"] == "drop_points" and e["chunk"] == 5]
    assert late and late[0]["n"] == 4  # all four points of the spiked chunk had passed
    assert s["idle_gaps"] >= 1


def test_a_dead_policy_ends_deployment_in_hold(tmp_path):
    from pss.robot.state_machine import SessionFault

    with pytest.raises(SessionFault, match="deployment inference failed"):
        _deploy(tmp_path, 0.3, episodes=3, faults=PolicyFaults(die_at=20))
    log = [json.loads(x) for x in open(tmp_path / "d.jsonl")]
    assert log[-1]["event"] == "fault"


def test_virtual_worker_releases_results_at_their_arrival_time():
    class Const:
        obs_dim, noise_dim, horizon, action_dim = 2, 2, 2, 1
        device = torch.device("cpu")

        def decode(self, obs, noise):
            return torch.zeros(1, 2, 1)

    clock = VirtualClock()
    w = VirtualWorker(TimedPolicy(Const(), clock, LatencyModel(0.3, 0.0)), clock)
    w.submit(np.zeros(2), torch.zeros(2), 0.0, 1, 0)
    assert w.poll() == [] and w.in_flight == 1
    clock.sleep(0.29)
    assert w.poll() == []
    clock.sleep(0.02)
    (r,) = w.poll()
    assert r.t_arrive == pytest.approx(0.3) and w.in_flight == 0
