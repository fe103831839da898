"""A robot session killed anywhere -- at a checkpoint write boundary, inside UPDATE, in the middle
of an episode -- resumes to exactly the uninterrupted session: the same replay, counters and
labelled episodes, its virtual clock and simulated draws continued, session.jsonl holding each
episode once. Every HOLD exits 2 with one line, and an operational flag may change on resume."""

import json

import pytest
import torch

from pss.cli import main
from pss.learning.learner import Learner
from pss.robot.commands import build_training_session
from pss.robot.policy import TimedPolicy
from pss.robot.state_machine import SessionFault
from tests.robot.test_session import args

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


class Crash(BaseException):
    """Stands for kill -9 (nothing after it is written)."""


def session_args(tmp_path, **kw):
    # dropped observations draw from the robot's stream: a resume must continue it too
    return args(tmp_path, episodes=4, warmup_blocks=4, obs_dropout=0.1, **kw)


def labels(run_dir):
    """Each labelled episode, with its clock time (exact: the clock is restored, not restarted)."""
    keep = ("episode", "attempt", "outcome", "blocks", "stored", "waypoints", "truncated", "t")
    return [
        {k: e.get(k) for k in keep}
        for e in map(json.loads, open(run_dir / "session.jsonl"))
        if e.get("phase") == "LABEL"
    ]


def observations(run_dir):
    """The sequence numbers every query and observation saw, and the stale ones asked again."""
    return [
        (e["phase"], e["episode"], e.get("obs_seq", e.get("seq")))
        for e in map(json.loads, open(run_dir / "session.jsonl"))
        if e.get("phase") in ("INFER", "OBSERVE", "STALE_OBS")
    ]


def state(session):
    rb = session.learner.replay
    rows = torch.cat(
        [
            rb.obs["state"][: len(rb)],
            rb.action[: len(rb)],
            rb.reward[: len(rb), None],
            rb.done[: len(rb), None],
        ],
        1,
    )
    return rows.clone(), dict(vars(session.learner.counters)), session.learner.sac.updates


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    d = tmp_path_factory.mktemp("u")
    s = build_training_session(session_args(d))
    s.run()
    stale = [x for x in observations(d / "s") if x[0] == "STALE_OBS"]
    assert stale  # the dropout stream is exercised
    return state(s), labels(d / "s"), s.clock.now(), observations(d / "s")


def check_same(resumed, run_dir, uninterrupted, resumed_from_checkpoint=True):
    (rows, counters, updates), labs, t_end, obs = uninterrupted
    r_rows, r_counters, r_updates = state(resumed)
    torch.testing.assert_close(r_rows, rows, atol=0, rtol=0)
    timed = ("update_seconds",)  # measured, not computed
    assert {k: v for k, v in r_counters.items() if k not in timed} == {
        k: v for k, v in counters.items() if k not in timed
    }
    assert r_updates == updates
    assert labels(run_dir) == labs  # each labelled episode once, as uninterrupted, same times
    assert observations(run_dir) == obs  # the same observations, dropped and fresh
    ev = [json.loads(x) for x in open(run_dir / "session.jsonl")]
    resume = [e for e in ev if e.get("phase") == "RESUME"]
    assert len(resume) == int(resumed_from_checkpoint)  # the attempt is marked
    if resume:
        i = ev.index(resume[0])
        assert resume[0]["t"] > 0 and resume[0]["t"] >= ev[i - 1]["t"]  # the clock continued
    # the virtual clock charges updates from the cost model, not their real duration: exact
    assert resumed.clock.now() == t_end


# (write, occurrence): the first checkpoint (after the first reset's update), the first LABEL,
# a checkpoint after a later reset (no replay write: nothing new), a later LABEL
WRITES = [
    ("replay", 1),
    ("manifest", 1),
    ("replay", 2),
    ("cleanup", 2),
    ("manifest", 3),
    ("cleanup", 4),
]


@pytest.mark.slow
@pytest.mark.parametrize("write,occurrence", WRITES)
def test_a_kill_at_a_checkpoint_write_resumes_to_the_uninterrupted_session(
    write, occurrence, uninterrupted, tmp_path
):
    s = build_training_session(session_args(tmp_path))
    seen = {"n": 0}

    def hook(name):
        if name == write:
            seen["n"] += 1
            if seen["n"] == occurrence:
                raise Crash

    s.learner.on_write = hook
    with pytest.raises(Crash):
        s.run()
    published = (tmp_path / "s" / "checkpoints" / "latest.pt").exists()
    assert published == ((write, occurrence) != ("replay", 1))  # no manifest before the first
    r = build_training_session(session_args(tmp_path))
    r.run()
    check_same(r, tmp_path / "s", uninterrupted, resumed_from_checkpoint=published)


@pytest.mark.slow
def test_a_kill_in_the_middle_of_an_episode_restores_its_scene(
    uninterrupted, tmp_path, monkeypatch
):
    real = TimedPolicy.query
    calls = {"n": 0}

    def dying(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 12:  # inside the third episode (5 queries of 4 waypoints each)
            raise Crash
        return real(self, *a, **k)

    monkeypatch.setattr(TimedPolicy, "query", dying)
    with pytest.raises(Crash):
        build_training_session(session_args(tmp_path)).run()
    monkeypatch.setattr(TimedPolicy, "query", real)
    r = build_training_session(session_args(tmp_path))
    r.run()
    check_same(r, tmp_path / "s", uninterrupted)
    ev = [json.loads(x) for x in open(tmp_path / "s" / "session.jsonl")]
    assert [e["phase"] for e in ev if e.get("phase") in ("RESUME", "RESTORE")] == [
        "RESUME",
        "RESTORE",
    ]


@pytest.mark.slow
def test_a_kill_inside_update_resumes_to_the_uninterrupted_session(
    uninterrupted, tmp_path, monkeypatch
):
    real = Learner.update
    calls = {"n": 0}

    def killed(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3 and self.owed:
            raise Crash
        return real(self, *a, **k)

    monkeypatch.setattr(Learner, "update", killed)
    with pytest.raises(SessionFault, match="the learner raised Crash"):  # the barrier holds
        build_training_session(session_args(tmp_path)).run()
    monkeypatch.setattr(Learner, "update", real)
    r = build_training_session(session_args(tmp_path))
    r.run()
    check_same(r, tmp_path / "s", uninterrupted)
    # the timing report counts each episode and reset once, and its wall time holds its parts
    from pss.robot.timing import timing_profile

    prof = timing_profile(tmp_path / "s")
    assert prof["episodes"] == 4 and prof["resets"] == 4 and prof["attempts"] == 2
    parts = prof["interaction_s"] + prof["reset_and_learning_s"]
    assert prof["wall_s"] >= parts - 1e-6 and prof["other_s"] >= 0


def test_a_barrier_timeout_exits_2_and_the_session_continues_with_a_larger_one(tmp_path, capsys):
    # the cost model charges 1 s a gradient step: an update outlasts a 2 s reset by seconds
    cli = [
        "robot", "train", "--sim", "fetch-pick-place", "--virtual-clock", "--episodes", "3",
        "--hidden", "32", "32", "--warmup-blocks", "0", "--max-waypoints", "12",
        "--reset-s", "2", "--reset-jitter-s", "0", "--run-dir", str(tmp_path / "s"),
        "--no-progress", "--update-cost-s", "1.0",
    ]  # fmt: skip
    assert main(cli + ["--barrier-timeout-s", "0.3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "barrier timeout" in err and "--barrier-timeout-s" in err
    ev = [json.loads(x) for x in open(tmp_path / "s" / "session.jsonl")]
    assert ev[-1]["phase"] == "HOLD"
    first = [x for x in open(tmp_path / "s" / "session.jsonl") if '"LABEL"' in x]
    assert len(first) == 1  # episode 0 was labelled; the timed-out update was never checkpointed
    # an operational flag: the same folder continues with a larger timeout
    assert main(cli + ["--barrier-timeout-s", "30"]) == 0
    labs = labels(tmp_path / "s")
    assert [x["episode"] for x in labs] == [0, 1, 2]
    lines = open(tmp_path / "s" / "session.jsonl").read().splitlines(keepends=True)
    assert [x for x in lines if '"LABEL"' in x][0] == first[0]  # episode 0 kept, not redone
    resume = [json.loads(x) for x in lines if '"RESUME"' in x]
    assert len(resume) == 1 and resume[0]["from_episode"] == 1
    assert not any('"HOLD"' in x for x in lines)  # the HOLD attempt was cut back


def test_a_learning_field_still_refuses_to_resume(tmp_path, capsys):
    cli = [
        "robot", "train", "--sim", "fetch-pick-place", "--virtual-clock", "--episodes", "1",
        "--hidden", "32", "32", "--warmup-blocks", "0", "--max-waypoints", "8",
        "--reset-s", "1", "--run-dir", str(tmp_path / "s"), "--no-progress",
    ]  # fmt: skip
    assert main(cli) == 0
    capsys.readouterr()
    assert main(cli + ["--episodes", "2", "--reset-s", "3", "--die-at-query", "999"]) == 0
    assert main(cli + ["--episodes", "2", "--max-waypoints", "12"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot.max_waypoints" in err


def test_rerunning_a_finished_session_changes_nothing_and_its_log_still_ends_in_done(
    tiny_fetch_session, tmp_path
):
    run = tmp_path / "s"
    first = tiny_fetch_session(run)
    first.run()
    first.lock.release()
    log = (run / "session.jsonl").read_bytes()
    assert json.loads(log.splitlines()[-1])["phase"] == "DONE"
    before = _folder(run)
    again = tiny_fetch_session(run)
    out = again.run()
    again.lock.release()
    assert out["episodes"] == 2
    assert (run / "session.jsonl").read_bytes() == log  # no RESUME line, the DONE kept
    assert _folder(run) == before  # and nothing else in the folder changed


def test_a_session_refused_at_its_resume_for_a_damaged_replay_changes_nothing(tmp_path, capsys):

    from pss.cli import main

    run = tmp_path / "s"
    argv = [
        "robot", "train", "--sim", "fetch-pick-place", "--virtual-clock", "--episodes", "2",
        "--hidden", "16", "16", "--warmup-blocks", "4", "--max-waypoints", "12",
        "--waypoints-per-block", "4", "--no-progress", "--run-dir", str(run),
    ]  # fmt: skip
    assert main(argv) == 0
    st = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    replay = run / "checkpoints" / st["replay_file"]
    replay.write_bytes(replay.read_bytes()[:100])

    def snapshot():
        return _folder(run)

    before = snapshot()
    capsys.readouterr()
    assert main([*argv[:-2], "--episodes", "3", "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "replay file" in err[0], err
    assert snapshot() == before  # config.json not rewritten, logs not cut


def _folder(run) -> dict[str, str]:
    """Every entry of a session folder: a file's digest, a folder as '/' (the lock file aside,
    which a process opens without writing)."""
    import hashlib

    return {
        str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "/"
        for p in sorted(run.rglob("*"))
        if p.name != ".lock"
    }
