"""A refactor leaves what a run computes unchanged: a seeded `pss train` smoke run reproduces the
committed reference (tests/reference/train_smoke.json, written by
scripts/behaviour_reference.py) evaluation for evaluation and log line for log line."""

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

REFERENCE = Path(__file__).resolve().parents[1] / "reference" / "train_smoke.json"


def test_a_seeded_smoke_run_reproduces_the_committed_reference(tmp_path):
    from scripts.behaviour_reference import FLAGS, PRESET, run_smoke

    ref = json.loads(REFERENCE.read_text())
    assert ref["command"] == f"pss train {PRESET} " + " ".join(FLAGS)  # the same run
    now = run_smoke(tmp_path / "run")
    assert now["evals"] == ref["evals"]  # success, intervals, lengths at the same steps
    assert len(now["train"]) == len(ref["train"])
    for a, b in zip(now["train"], ref["train"], strict=True):
        assert a.keys() == b.keys() and a["event"] == b["event"]
        for k, v in b.items():
            if isinstance(v, float):
                assert math.isclose(a[k], v, rel_tol=1e-5, abs_tol=1e-7), (a["event"], k)
            else:
                assert a[k] == v, (a["event"], k)
