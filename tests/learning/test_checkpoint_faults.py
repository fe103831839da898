"""Checkpoints publish as one unit: a run killed at any write boundary -- the first checkpoint's
included -- and started again with the same command ends exactly as the uninterrupted run does
(evals.csv, the replay's contents, the counters, the actor, metrics.jsonl's events)."""

import csv
import dataclasses
import json

import pytest
import torch

from pss.experiments.runner import train
from pss.learning.learner import load_run_checkpoint
from pss.learning.presets import preset
from pss.observation import ObservationSpec
from pss.rl.replay import ReplayBuffer
from pss.rl.sac import SACConfig

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


class Crash(BaseException):
    """Stands for kill -9 at a write boundary (nothing after it is written)."""


def cfg(run_dir):
    # SAC trains from the start (a 4-step warm-up, 4 gradient steps per vector step), so a
    # resume that drew from a restored stream twice would change every later number
    return dataclasses.replace(
        preset("diffusion-fetch-pick-place-pss"),
        n_envs=2,
        total_env_steps=300,
        eval_every=120,  # 0, 120, 240; the steps after 240 end in a checkpoint of their own
        eval_episodes=2,
        eval_n_envs=2,
        eval_base=True,
        warmup_steps=4,
        updates_per_vector_step=4.0,
        sac=SACConfig(hidden=(32, 32), batch_size=32),
        probe_n=8,
        replay_capacity=5000,
        log_every=50,  # not a divisor of eval_every: train/* sums straddle the checkpoints
        run_dir=run_dir,
        progress=False,
        device="cpu",
        seed=5,
    )


def outcome(run):
    """Everything a resume must reproduce."""
    rows = [
        {k: v for k, v in r.items() if k != "wall_s"}
        for r in csv.DictReader(open(run / "evals.csv"))
    ]
    st = load_run_checkpoint(run / "checkpoints" / "latest.pt")
    rb = ReplayBuffer(5000, ObservationSpec.state(28), 8)
    rb.load(run / "checkpoints" / st["replay_file"])
    events = [
        {k: v for k, v in json.loads(x).items() if k != "time" and not k.startswith("time/")}
        for x in open(run / "metrics.jsonl")
    ]
    resumes = [e for e in events if e["event"] == "resume"]
    events = [e for e in events if e["event"] != "resume"]
    best = torch.load(run / "checkpoints" / "best_actor.pt", weights_only=True)
    return rows, st, rb, events, resumes, best


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run = train(cfg(tmp_path_factory.mktemp("u") / "run"))
    return outcome(run)


# every boundary at the first checkpoint (right after the step-0 evaluation), and later ones
CASES = [
    ("base", 1),
    ("evals", 1),
    ("metrics", 1),
    ("best", 1),
    ("replay", 1),
    ("manifest", 1),
    ("cleanup", 1),
    ("evals", 3),
    ("replay", 2),
    ("manifest", 3),
    ("cleanup", 4),  # the final checkpoint of the segment after the last evaluation
]


@pytest.mark.slow
@pytest.mark.parametrize("boundary,occurrence", CASES)
def test_a_kill_at_a_write_boundary_resumes_to_the_uninterrupted_run(
    boundary, occurrence, uninterrupted, tmp_path
):
    seen = {"n": 0}

    def hook(name):
        if name == boundary:
            seen["n"] += 1
            if seen["n"] == occurrence:
                raise Crash(f"{name} #{occurrence}")

    run = tmp_path / "run"
    with pytest.raises(Crash):
        train(cfg(run), on_write=hook)
    manifest = run / "checkpoints" / "latest.pt"
    at = load_run_checkpoint(manifest)["counters"]["env_steps"] if manifest.exists() else None
    train(cfg(run))  # the same command, after the "kill"
    rows, st, rb, events, resumes, best = outcome(run)
    ref_rows, ref_st, ref_rb, ref_events, _, ref_best = uninterrupted
    # it continued from the checkpoint the kill left (none: afresh; the final one: nothing to do)
    assert [e["env_steps"] for e in resumes] == ([] if at is None or at >= 300 else [at])
    assert rows == ref_rows  # one row per evaluation, the same numbers
    wall = ("update_seconds",)  # time measured, not computed
    assert {k: v for k, v in st["counters"].items() if k not in wall} == {
        k: v for k, v in ref_st["counters"].items() if k not in wall
    }
    assert len(rb) == len(ref_rb)
    for name in ("action", "reward", "done"):
        torch.testing.assert_close(
            getattr(rb, name)[: len(rb)], getattr(ref_rb, name)[: len(rb)], atol=0, rtol=0
        )
    for name in ("obs", "next_obs"):
        for feature, stored in getattr(rb, name).items():
            torch.testing.assert_close(
                stored[: len(rb)], getattr(ref_rb, name)[feature][: len(rb)], atol=0, rtol=0
            )
    for k, v in ref_st["sac"]["actor"].items():
        torch.testing.assert_close(st["sac"]["actor"][k], v, atol=0, rtol=0)
    # every logged line once, with the same numbers (train/* averages included)
    assert len(events) == len(ref_events)
    for a, b in zip(events, ref_events, strict=True):
        assert (
            a.keys() == b.keys() and a["event"] == b["event"] and a["env_steps"] == b["env_steps"]
        )
        for k, v in b.items():
            if isinstance(v, float):
                assert a[k] == pytest.approx(v, rel=1e-6, abs=1e-9), (a["event"], k)
            else:
                assert a[k] == v, (a["event"], k)
    assert (best["env_steps"], best["success_rate"]) == (
        ref_best["env_steps"],
        ref_best["success_rate"],
    )
    replays = sorted(p.name for p in (run / "checkpoints").glob("replay*"))
    assert replays == [st["replay_file"]]  # nothing unpublished left behind


def test_the_last_segment_is_checkpointed_and_a_finished_run_is_final(uninterrupted, tmp_path):
    rows, st, *_ = uninterrupted
    # 300 env steps: evaluations at 0, 120, 240; the steps after the last one are checkpointed
    assert [int(r["env_steps"]) for r in rows][-1] < 300 <= st["counters"]["env_steps"]
    run = tmp_path / "run"
    train(cfg(run))
    files = ("checkpoints/latest.pt", "metrics.jsonl", "evals.csv")
    before = {f: (run / f).read_bytes() for f in files}
    train(cfg(run))  # a finished run: nothing is redone and nothing is logged
    assert {f: (run / f).read_bytes() for f in files} == before


def test_a_refused_resume_changes_nothing_on_disk(tmp_path):
    from pss.errors import PSSError

    run = tmp_path / "run"
    train(dataclasses.replace(cfg(run), total_env_steps=100))
    snapshot = {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(PSSError, match=r"different \['k'\]"):
        train(dataclasses.replace(cfg(run), total_env_steps=100, k=4))
    after = {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert after == snapshot


def test_a_second_writer_is_refused_while_a_run_holds_its_folder(tmp_path):
    from pss.errors import PSSError
    from pss.utils.folders import RunLock

    run = tmp_path / "run"
    with RunLock(run), pytest.raises(PSSError, match="in use by another process"):
        train(cfg(run))
