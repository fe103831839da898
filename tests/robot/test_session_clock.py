"""A virtual-clock session is a pure function of its seed (learning is charged from the cost
model, the measured durations kept apart in updates.jsonl), the overlap-disabled control learns
the same things and only waits longer, and `pss robot report --control` compares the two arms
paired by seed."""

import json
import time

import pytest

from pss.cli import main
from pss.errors import PSSError
from pss.learning.learner import Learner
from pss.robot.args import RobotTrainArgs
from pss.robot.commands import ROBOT_WARMUP_EPISODES, build_training_session, robot_warmup_blocks
from pss.robot.timing import compare_timing, timing_profile
from tests.robot.test_session import args, phases

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

COST = 0.05  # seconds charged per gradient step in these tests


def run(tmp_path, name, **kw):
    kw = {"episodes": 3, "warmup_blocks": 2, "update_cost_s": COST} | kw
    s = build_training_session(args(tmp_path, run_dir=tmp_path / name, **kw))
    s.run()
    return s


def updates(run_dir):
    return [json.loads(x) for x in open(run_dir / "updates.jsonl")]


@pytest.mark.parametrize("overlap", [True, False])
def test_a_virtual_session_is_a_pure_function_of_its_seed(tmp_path, monkeypatch, overlap):
    # without overlap every update's time is on the robot's critical path
    fast = run(tmp_path, "fast", overlap=overlap)
    real = Learner.update

    def slow(self, *a, **k):  # a slower machine: every update takes 0.2 s more
        n = real(self, *a, **k)
        if n:
            time.sleep(0.2)
        return n

    monkeypatch.setattr(Learner, "update", slow)
    slowed = run(tmp_path, "slow", overlap=overlap)
    # the whole log, times included, byte for byte
    text = (tmp_path / "fast" / "session.jsonl").read_text()
    assert text == (tmp_path / "slow" / "session.jsonl").read_text()
    assert fast.clock.now() == slowed.clock.now()
    # the log charges the cost model: updates x COST for every UPDATE that learned
    ups = [e for e in phases(tmp_path / "fast") if e["phase"] in ("UPDATE", "FINAL_UPDATE")]
    assert sum(e["updates"] for e in ups) > 0
    assert ups[-1]["phase"] == "FINAL_UPDATE" and ups[-1]["updates"] > 0  # on the clock's path
    for e in ups:
        assert e["update_s"] == pytest.approx(e["updates"] * COST)
    # the measured durations are kept, apart, and they did differ
    mf, ms = updates(tmp_path / "fast"), updates(tmp_path / "slow")
    assert [r["updates"] for r in mf] == [e["updates"] for e in ups] == [r["updates"] for r in ms]
    assert all(r["charged_s"] == pytest.approx(r["updates"] * COST) for r in mf + ms)
    assert all(r["overlap"] is overlap for r in mf)
    learned = [i for i, r in enumerate(mf) if r["updates"]]
    assert learned and all(ms[i]["measured_s"] >= 0.2 for i in learned)  # the slowdown's sleep
    # and the timing profile reports them beside the charged time, which did not move
    pf, ps = timing_profile(tmp_path / "fast"), timing_profile(tmp_path / "slow")
    assert pf["learning_s"] == ps["learning_s"] > 0
    resets_learned = sum(1 for e in ups if e["phase"] == "UPDATE" and e["updates"])
    assert ps["learning_measured_s"] >= 0.2 * resets_learned > 0


def test_on_a_virtual_clock_max_update_s_caps_the_charged_steps(tmp_path):
    # 0.29 s at 0.05 s a step: at most 5 whole steps per reset, the rest of the debt carried over
    s = run(tmp_path, "cap", warmup_blocks=0, gradient_steps_per_block=4.0, max_update_s=0.29)
    ups = [e for e in phases(tmp_path / "cap") if e["phase"] == "UPDATE"]
    assert max(e["updates"] for e in ups) == 5
    assert any(e["owed_after"] > 0 for e in ups)
    assert s.learner.sac.updates == sum(
        e["updates"] for e in phases(tmp_path / "cap") if e["phase"] in ("UPDATE", "FINAL_UPDATE")
    )


def spied_run(tmp_path, name, monkeypatch, **kw):
    """A session that notes the session clock's time as each update begins. With overlap the
    operator's reset waits (up to 10 s) for the update to have begun, so the time noted is
    the reset's start if, and only if, the update started with the reset."""
    import threading

    started, began = [], threading.Event()
    real = Learner.update
    holder = {}

    def spy(self, *a, **k):
        started.append(holder["clock"].now())
        began.set()
        return real(self, *a, **k)

    monkeypatch.setattr(Learner, "update", spy)
    s = build_training_session(
        args(
            tmp_path, episodes=3, warmup_blocks=2, run_dir=tmp_path / name, update_cost_s=COST, **kw
        )
    )
    holder["clock"] = s.clock
    reset = s.operator.reset

    def waiting_reset(robot, attempt):
        if s.cfg.overlap:
            began.wait(10)
            began.clear()
        reset(robot, attempt)

    s.operator.reset = waiting_reset
    s.run()
    monkeypatch.setattr(Learner, "update", real)
    return s, started


def test_the_overlap_disabled_control_learns_the_same_and_only_waits(tmp_path, monkeypatch):
    with_overlap, started_on = spied_run(tmp_path, "on", monkeypatch)
    s, started = spied_run(tmp_path, "off", monkeypatch, overlap=False)
    on, off = phases(tmp_path / "on"), phases(tmp_path / "off")
    # everything else equal: the same episodes, outcomes, queries, replay and SAC steps
    keep = ("phase", "episode", "outcome", "blocks", "waypoints", "obs_seq", "latency_s")
    assert [{k: e.get(k) for k in keep} for e in on] == [{k: e.get(k) for k in keep} for e in off]
    assert len(with_overlap.learner.replay) == len(s.learner.replay)
    assert with_overlap.learner.sac.updates == s.learner.sac.updates
    for a, b in zip(
        with_overlap.learner.sac.actor.state_dict().values(),
        s.learner.sac.actor.state_dict().values(),
        strict=True,
    ):
        assert (a == b).all()
    # without overlap each update starts when its reset has ended, and the robot waits for all
    # of it; with overlap it starts with the reset and hides inside it (5 +- 1 s against a few
    # charged tenths)
    resets = [e["t"] for e in off if e["phase"] == "RESET"]
    upd_off = [e for e in off if e["phase"] == "UPDATE"]
    assert started[: len(resets)] == pytest.approx(resets)
    reset_starts = [e["t"] for e in on if e["phase"] == "RESET_START"]
    assert started_on[: len(reset_starts)] == pytest.approx(reset_starts)
    assert all(
        r - a > 1.0
        for r, a in zip([e["t"] for e in on if e["phase"] == "RESET"], reset_starts, strict=True)
    )
    for e in upd_off:
        assert e["barrier_wait_s"] == pytest.approx(e["updates"] * COST)
    assert sum(e["barrier_wait_s"] for e in upd_off) > 0
    assert all(e["barrier_wait_s"] == 0 for e in on if e["phase"] == "UPDATE")
    assert off[-1]["t"] - on[-1]["t"] == pytest.approx(
        sum(e["barrier_wait_s"] for e in upd_off), abs=1e-6
    )


def test_report_puts_the_arms_side_by_side_paired_by_seed(tmp_path, capsys):
    for seed in (0, 1):
        run(tmp_path, f"on{seed}", seed=seed)
        run(tmp_path, f"off{seed}", seed=seed, overlap=False)
    on = [tmp_path / "on0", tmp_path / "on1"]
    off = [tmp_path / "off0", tmp_path / "off1"]
    cmp = compare_timing(on, off)
    assert cmp["seeds"] == [0, 1] and cmp["n"] == 2
    rows = {r["key"]: r for r in cmp["rows"]}
    for seed, a, b in ((0, on[0], off[0]), (1, on[1], off[1])):
        pa, pb = timing_profile(a), timing_profile(b)
        i = cmp["seeds"].index(seed)
        # the control waits for every measured update; with overlap none outlasts its reset
        measured = sum(r["measured_s"] for r in updates(b) if r["phase"] == "UPDATE")
        assert pb["added_wait_measured_s"] == pytest.approx(measured)
        assert pa["added_wait_measured_s"] == 0.0
        d = rows["added_wait_measured_s"]["per_seed_difference"][i]
        assert d == pytest.approx(measured, abs=1e-6)  # differences are kept to the microsecond
        # the control's session is longer by exactly the measured wait, all else equal
        assert rows["wall_measured_s"]["per_seed_difference"][i] == pytest.approx(
            measured, abs=1e-6
        )
        # the same durations, read off a clock that runs later: equal to the microsecond, and
        # kept as exact zeros (no t test of rounding noise)
        assert rows["interaction_s"]["per_seed_difference"][i] == 0.0
        assert rows["reset_total_s"]["per_seed_difference"][i] == 0.0
        measured_on = sum(r["measured_s"] for r in updates(a) if r["phase"] == "UPDATE")
        assert rows["learning_measured_s"]["per_seed_difference"][i] == pytest.approx(
            measured - measured_on, abs=1e-6
        )
        assert pa["wall_measured_s"] == pytest.approx(pa["wall_s"])  # nothing waited: as logged
    from scipy import stats

    r = rows["added_wait_measured_s"]
    d = r["per_seed_difference"]
    assert r["difference"] == pytest.approx(sum(d) / 2)
    half = (
        stats.t.ppf(0.975, 1) * abs(d[0] - d[1]) / 2
    )  # t(1) x sd / sqrt(2), sd = |d0 - d1| / sqrt 2
    assert (r["ci_low"], r["ci_high"]) == pytest.approx(
        (r["difference"] - half, r["difference"] + half)
    )
    assert r["p"] == pytest.approx(stats.ttest_1samp(d, 0.0).pvalue)
    zero = rows["interaction_s"]
    assert zero["difference"] == 0.0 and zero["p"] != zero["p"]  # NaN: nothing to test
    # the CLI writes the table
    rc = main(
        [
            "robot",
            "report",
            *map(str, on),
            "--control",
            *map(str, off),
            "--out",
            str(tmp_path / "cmp"),
        ]
    )
    assert rc == 0
    md = (tmp_path / "cmp" / "timing_comparison.md").read_text()
    assert "n = 2" in md and "added wait, measured (s)" in md
    assert json.loads((tmp_path / "cmp" / "timing_comparison.json").read_text())["n"] == 2
    # arms given the wrong way round: one line
    with pytest.raises(PSSError, match="--no-overlap ones after --control"):
        compare_timing(off, on)


def test_the_robot_warm_up_defaults_to_a_few_episodes_of_blocks(tmp_path):
    assert ROBOT_WARMUP_EPISODES == 5  # docs/robot.md states five episodes' worth
    a = RobotTrainArgs(sim="fetch-pick-place", waypoints_per_block=5)
    assert robot_warmup_blocks(a, 50) == ROBOT_WARMUP_EPISODES * 10
    assert robot_warmup_blocks(a, 24) == ROBOT_WARMUP_EPISODES * 5  # a partial last block
    assert robot_warmup_blocks(RobotTrainArgs(warmup_blocks=3), 50) == 3
    s = build_training_session(args(tmp_path, warmup_blocks=None, episodes=1))
    try:
        assert s.learner.warmup_steps == ROBOT_WARMUP_EPISODES * 5  # max_waypoints 24, blocks of 5
        rec = json.loads((tmp_path / "s" / "config.json").read_text())["robot"]
        assert rec["warmup_blocks"] == ROBOT_WARMUP_EPISODES * 5  # recorded resolved
    finally:
        s.learner.close()
        s.lock.release()
        s.policy.gen.close()
