"""Write (or check) the behaviour reference of a seeded `pss train` smoke run.

The run is `pss train diffusion-fetch-pick-place-pss` at a seconds-long size (flags below). Its
evaluations (without wall times) and the SAC metrics of every `train` log line are what a
refactor must leave unchanged; `tests/experiments/test_behaviour.py` reruns it and compares.

    python scripts/behaviour_reference.py tests/reference/train_smoke.json   # write

The run goes in a child process whose environment pins the numerics that vary between machines
(``PINNED_ENV``, after dropping any inherited setting of the same libraries): Intel MKL, torch's
CPU matrix library, picks its kernels by the processor (AVX-512 ones on Intel, others on AMD),
and at 4 evaluation episodes a last-digit difference in a decoded chunk can turn a success into
a failure. ``MKL_CBWR=COMPATIBLE`` is MKL's conditional numerical reproducibility mode (the same
results on every x86 processor for one MKL build and thread count); ``ATEN_CPU_CAPABILITY=avx2``
makes torch's own vectorised kernels the AVX2 ones on AVX-512 machines too (on AMD EPYC with
AVX-512 both gave byte-identical runs here; the scalar ``default`` kernels did not). oneDNN and
numpy's OpenBLAS are not pinned: this preset's path does not reach them (the top basis needs no
QR). The reference records the library versions it was written with (``platform``); the test
compares only on the same versions, since a new MuJoCo or Gymnasium may move the physics, and
``scripts/constraints-dev.txt`` holds the test install at those versions.
"""

from __future__ import annotations

import csv
import json
import os
import platform as _platform
import signal
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path

FLAGS = [
    "--seed", "3",
    "--total-env-steps", "480",
    "--eval-every", "160",
    "--eval-episodes", "4",
    "--n-envs", "2",
    "--eval-n-envs", "2",
    "--warmup-steps", "10",
    "--updates-per-vector-step", "2",
    "--sac.hidden", "32", "32",
    "--sac.batch-size", "32",
    "--probe-n", "8",
    "--replay-capacity", "5000",
    "--log-every", "80",
    "--no-progress",
    "--device", "cpu",
]  # fmt: skip
PRESET = "diffusion-fetch-pick-place-pss"
# Read when each library starts, so they are set in a fresh process, never by changing os.environ
# of one that may already have run a matrix product. Threads: the runner sets torch's count from
# TrainConfig.threads (1); the two variables keep MKL's own pool at the one CBWR's guarantee needs.
PINNED_ENV = {
    "MKL_CBWR": "COMPATIBLE",
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
}
# inherited settings of the numerical libraries that would change the child's kernels (KMP_: Intel
# OpenMP's, as the ATen parallel backend; a conda build that needs KMP_DUPLICATE_LIB_OK is not
# this project's x86 pip install)
_DROPPED_PREFIXES = ("MKL_", "ATEN_", "OMP_", "KMP_", "DNNL_", "ONEDNN_", "OPENBLAS_", "NPY_")
# the libraries whose numerics the run's figures depend on (physics, decoder, SAC)
VERSIONED = ("torch", "numpy", "mujoco", "gymnasium", "gymnasium-robotics")
CHILD_TIMEOUT_S = 600


def library_versions() -> dict[str, str]:
    """The public versions of VERSIONED in this environment (``2.13.0+cpu`` -> ``2.13.0``: the
    local build tag names the accelerator, not the CPU numerics)."""
    return {name: metadata.version(name).split("+")[0] for name in VERSIONED}


def platform_record() -> dict:
    """The library versions, processor and pinned settings of this process (the reference's
    ``platform``), read before the run sets any thread count: ``versions`` decides whether two
    runs can be compared, the rest explains and lets the test check that the pins took."""
    import torch

    mkl_threads = -1  # torch reports MKL's own pool only in its parallel_info text
    for line in torch.__config__.parallel_info().splitlines():
        if "mkl_get_max_threads()" in line:
            mkl_threads = int(line.rsplit(":", 1)[1])

    cpu = _platform.processor() or _platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "versions": library_versions(),
        "cpu": cpu,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "mkl_threads": mkl_threads,
        "mkl": torch.backends.mkl.is_available(),
        "pid": os.getpid(),
        "pinned_env": {k: os.environ.get(k, "") for k in PINNED_ENV},
        # every setting of the pinned libraries this process saw (the pins and nothing inherited)
        "numerics_env": {k: v for k, v in os.environ.items() if k.startswith(_DROPPED_PREFIXES)},
    }


def run_smoke(run_dir: Path) -> dict:
    """Run the smoke configuration into ``run_dir`` in this process; its evaluations, train
    metrics and platform. Numerics are pinned only if this process started with PINNED_ENV:
    use :func:`run_smoke_pinned` to compare with the reference."""
    from pss.cli import main

    platform = platform_record()  # before the runner sets torch's thread count
    rc = main(["train", PRESET, *FLAGS, "--run-dir", str(run_dir)])
    if rc != 0:
        raise SystemExit(f"pss train exited {rc}")
    evals = [
        {k: v for k, v in row.items() if k != "wall_s"}
        for row in csv.DictReader(open(run_dir / "evals.csv"))
    ]
    train = []
    for line in open(run_dir / "metrics.jsonl"):
        rec = json.loads(line)
        if rec.get("event") in ("train", "init"):
            train.append(
                {k: v for k, v in rec.items() if k not in ("time",) and not k.startswith("time/")}
            )
    return {
        "command": f"pss train {PRESET} " + " ".join(FLAGS),
        "platform": platform,
        "evals": evals,
        "train": train,
    }


def child_env(environ: Mapping[str, str]) -> dict[str, str]:
    """``environ`` without any setting of the numerical libraries (``_DROPPED_PREFIXES``), plus
    PINNED_ENV: the smoke child's environment."""
    env = {k: v for k, v in environ.items() if not k.startswith(_DROPPED_PREFIXES)}
    return {**env, **PINNED_ENV}


def run_smoke_pinned(run_dir: Path) -> dict:
    """:func:`run_smoke` in a child process started with PINNED_ENV (the only way the pins take
    effect once torch has run in this one); ``run_dir`` must not hold an earlier run."""
    run_dir = Path(run_dir).resolve()
    out = run_dir.parent / f"{run_dir.name}.smoke.json"
    out.unlink(missing_ok=True)
    env = child_env(os.environ)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(run_dir), str(out)]
    # its own process group, so a timeout ends the env workers with it
    child = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        said, _ = child.communicate(timeout=CHILD_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        said, _ = child.communicate()
        raise RuntimeError(
            f"the smoke run took over {CHILD_TIMEOUT_S} s:\n{said[-4000:]}"
        ) from None
    if child.returncode != 0:
        raise RuntimeError(f"the smoke run failed (exit {child.returncode}):\n{said[-4000:]}")
    return json.loads(out.read_text())


if __name__ == "__main__":
    if sys.argv[1] == "--child":  # run_smoke_pinned's child: run, then write the result
        Path(sys.argv[3]).write_text(json.dumps(run_smoke(Path(sys.argv[2]))))
        raise SystemExit(0)
    target = Path(sys.argv[1])
    with tempfile.TemporaryDirectory() as d:
        ref = run_smoke_pinned(Path(d) / "run")
    del ref["platform"]["pid"], ref["platform"]["numerics_env"]  # only for the test's checks
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(ref, indent=1) + "\n")
    print(f"wrote {target}: {len(ref['evals'])} evaluations, {len(ref['train'])} log lines")
