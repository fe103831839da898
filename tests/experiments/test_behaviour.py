"""A refactor leaves what a run computes unchanged: a seeded `pss train` smoke run reproduces the
committed reference (tests/reference/train_smoke.json, written by
scripts/behaviour_reference.py) evaluation for evaluation and log line for log line.

Both sides run in a child process with MKL's reproducible mode and torch's AVX2 kernels pinned
(scripts/behaviour_reference.py says why), and they are compared only on the library versions
the reference was written with; scripts/constraints-dev.txt holds the test install at those."""

import json
import math
import os
import platform
from pathlib import Path

import pytest

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

REFERENCE = Path(__file__).resolve().parents[1] / "reference" / "train_smoke.json"


@pytest.fixture(scope="module")
def reference() -> dict:
    return json.loads(REFERENCE.read_text())


def _on_x86_with_avx2() -> bool:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        return " avx2" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    if not _on_x86_with_avx2():  # the pins (MKL's CBWR, ATen's AVX2 kernels) are x86 ones
        pytest.skip(f"the pinned smoke run needs an x86-64 CPU with AVX2 ({platform.machine()})")
    from scripts.behaviour_reference import run_smoke_pinned

    return run_smoke_pinned(tmp_path_factory.mktemp("behaviour") / "run")


def test_the_child_environment_drops_inherited_numerics_settings_and_adds_the_pins():
    from scripts.behaviour_reference import PINNED_ENV, child_env

    parent = {"PATH": "/bin", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2", "ATEN_CPU_CAPABILITY": "default"}
    parent |= {"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": "AVX2", "KMP_X": "1"}
    assert child_env(parent) == {"PATH": "/bin", **PINNED_ENV}


def test_the_smoke_run_applies_the_pins_in_a_child_process(smoke):
    from scripts.behaviour_reference import PINNED_ENV

    seen = smoke["platform"]  # read in the child before the run set any thread count
    assert seen["pid"] != os.getpid()  # a fresh process: MKL and ATen read the pins at start
    assert seen["pinned_env"] == PINNED_ENV
    assert seen["numerics_env"] == PINNED_ENV  # and nothing inherited beside them
    assert seen["torch_cpu_capability"] == "AVX2"  # ATen took the pinned kernels
    assert seen["torch_threads"] == 1 and seen["mkl_threads"] == 1  # CBWR is per thread count
    assert seen["mkl"]  # MKL is in this torch (whether CBWR took is not observable from torch)


def test_a_seeded_smoke_run_reproduces_the_committed_reference(smoke, reference):
    from scripts.behaviour_reference import FLAGS, PRESET, VERSIONED

    ref, now = reference, smoke
    assert ref["command"] == f"pss train {PRESET} " + " ".join(FLAGS)  # the same run
    assert ref["platform"]["pinned_env"] == now["platform"]["pinned_env"]
    was, is_ = ref["platform"]["versions"], now["platform"]["versions"]
    moved = {n: (was.get(n), is_.get(n)) for n in VERSIONED if was.get(n) != is_.get(n)}
    if moved:
        pytest.skip(
            "the reference was written with other library versions ("
            + ", ".join(f"{name} {a} -> {b}" for name, (a, b) in moved.items())
            + "); install with scripts/constraints-dev.txt, or rewrite the reference with "
            "scripts/behaviour_reference.py on a commit whose behaviour is known"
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
