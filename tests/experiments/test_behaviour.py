"""A refactor leaves what a run computes unchanged: a seeded `pss train` smoke run reproduces the
committed reference (tests/reference/train_smoke.json, written by
scripts/behaviour_reference.py) evaluation for evaluation and log line for log line.

Both sides run in a child process with MKL's reproducible mode and torch's AVX2 kernels pinned
(scripts/behaviour_reference.py says why), and they are compared only on the library versions
the reference was written with; scripts/constraints-dev.txt holds the test install at those."""

import json
import math
import os
from pathlib import Path

import pytest

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

REFERENCE = Path(__file__).resolve().parents[1] / "reference" / "train_smoke.json"


@pytest.fixture(scope="module")
def reference() -> dict:
    return json.loads(REFERENCE.read_text())


@pytest.fixture(scope="module")
def smoke(tmp_path_factory, reference):
    from scripts.behaviour_reference import VERSIONED, library_versions, run_smoke_pinned

    now, was = library_versions(), reference["platform"]["versions"]
    moved = {n: (was.get(n), now.get(n)) for n in VERSIONED if was.get(n) != now.get(n)}
    if moved:  # decided before the run: the child imports the same installed libraries
        pytest.skip(
            "the reference was written with other library versions ("
            + ", ".join(f"{name} {a} -> {b}" for name, (a, b) in moved.items())
            + "); install with scripts/constraints-dev.txt, or rewrite the reference with "
            "scripts/behaviour_reference.py on a commit whose behaviour is known"
        )
    return run_smoke_pinned(tmp_path_factory.mktemp("behaviour") / "run")


def test_the_smoke_run_applies_the_pins_in_a_child_process(smoke):
    from scripts.behaviour_reference import PINNED_ENV

    seen = smoke["platform"]
    assert seen["pid"] != os.getpid()  # a fresh process: MKL and ATen read the pins at start
    assert seen["pinned_env"] == PINNED_ENV
    assert seen["torch_cpu_capability"] == "AVX2"  # ATen took the pinned kernels
    assert seen["mkl"] and seen["torch_threads"] == 1


def test_a_seeded_smoke_run_reproduces_the_committed_reference(smoke, reference):
    from scripts.behaviour_reference import FLAGS, PRESET

    ref, now = reference, smoke
    assert ref["command"] == f"pss train {PRESET} " + " ".join(FLAGS)  # the same run
    assert ref["platform"]["pinned_env"] == now["platform"]["pinned_env"]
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
