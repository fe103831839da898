"""A refactor leaves what a run computes unchanged: a seeded `pss train` smoke run reproduces the
committed reference (tests/reference/train_smoke.json, written by
scripts/behaviour_reference.py) evaluation for evaluation and log line for log line.

Both sides run with MKL's numerics pinned (MKL_CBWR=COMPATIBLE, one thread), so the processor
does not decide; they are compared only on the library versions the reference was written with."""

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

REFERENCE = Path(__file__).resolve().parents[1] / "reference" / "train_smoke.json"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    from scripts.behaviour_reference import run_smoke_pinned

    return run_smoke_pinned(tmp_path_factory.mktemp("behaviour") / "run")


def test_the_smoke_run_pins_mkl_numerics_in_its_own_process(smoke):
    from scripts.behaviour_reference import PINNED_ENV

    assert smoke["platform"]["pinned_env"] == PINNED_ENV  # the child saw the pins


def test_a_seeded_smoke_run_reproduces_the_committed_reference(smoke):
    from scripts.behaviour_reference import FLAGS, PRESET

    ref = json.loads(REFERENCE.read_text())
    assert ref["command"] == f"pss train {PRESET} " + " ".join(FLAGS)  # the same run
    assert ref["platform"]["pinned_env"] == smoke["platform"]["pinned_env"]
    now = smoke
    moved = {
        name: (was, now["platform"]["versions"].get(name))
        for name, was in ref["platform"]["versions"].items()
        if now["platform"]["versions"].get(name) != was
    }
    if moved:
        pytest.skip(
            "the reference was written with other library versions ("
            + ", ".join(f"{name} {was} -> {is_}" for name, (was, is_) in moved.items())
            + "); rewrite it with scripts/behaviour_reference.py on a commit whose behaviour is known"
        )
    where = f"reference on {ref['platform']['cpu']}, this run on {now['platform']['cpu']}"
    assert now["evals"] == ref["evals"], where  # success, intervals, lengths at the same steps
    assert len(now["train"]) == len(ref["train"])
    for a, b in zip(now["train"], ref["train"], strict=True):
        assert a.keys() == b.keys() and a["event"] == b["event"]
        for k, v in b.items():
            if isinstance(v, float):
                assert math.isclose(a[k], v, rel_tol=1e-5, abs_tol=1e-7), (a["event"], k, where)
            else:
                assert a[k] == v, (a["event"], k, where)
