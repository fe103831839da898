"""Every bad input a user can give ends in one line `pss: error: ...` naming the file or field and
the expected form, exit code 2, and no traceback. One row per case: a new case is one row.

Each row: (id, a function that writes the bad input into a folder and returns the argv, a
fragment the one line must contain)."""

from __future__ import annotations

import json
import shutil
import socket
from pathlib import Path

import numpy as np
import pytest
import torch

from pss.cli import main

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


class Evil:
    def __reduce__(self):
        return (print, ("this must never run",))


SHARED: dict[str, Path] = {}
"""The small finished training run the rows copy and damage (made once, by ``small_run``)."""


def _run_folder(tmp: Path) -> Path:
    dst = tmp / "run"
    shutil.copytree(SHARED["run"], dst)
    return dst


def _object_npz(path: Path, key: str = "obs") -> None:
    """``path`` with every array it had, but ``key`` replaced by an object array (a pickle)."""
    arrays = {}
    if path.exists():
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    arrays[key] = np.array([Evil()], dtype=object)
    tmp = path.with_name("x.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def _truncate(path: Path, keep: int = 40) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: min(keep, len(data) // 2)])


def replay_object(tmp):
    run = _run_folder(tmp)
    st = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    _object_npz(run / "checkpoints" / st["replay_file"])
    return [
        "train",
        "diffusion-fetch-pick-place-pss",
        *TINY,
        "--total-env-steps",
        "400",
        "--run-dir",
        str(run),
    ]


def replay_truncated(tmp):
    run = _run_folder(tmp)
    st = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    _truncate(run / "checkpoints" / st["replay_file"])
    return [
        "train",
        "diffusion-fetch-pick-place-pss",
        *TINY,
        "--total-env-steps",
        "400",
        "--run-dir",
        str(run),
    ]


def basis_object(tmp):
    run = _run_folder(tmp)
    _object_npz(run / "basis.npz", "V")
    return ["eval", str(run), "--episodes", "1", "--n-envs", "1", "--no-progress"]


def basis_truncated(tmp):
    run = _run_folder(tmp)
    _truncate(run / "basis.npz")
    return ["eval", str(run), "--episodes", "1", "--n-envs", "1", "--no-progress"]


def config_truncated(tmp):
    run = _run_folder(tmp)
    _truncate(run / "config.json", 30)
    return ["eval", str(run), "--episodes", "1", "--n-envs", "1", "--no-progress"]


def normalization_object(tmp):
    from pss.generators.zoo import builtin_checkpoint

    _object_npz(tmp / "norm.npz", "obs_min")
    ck = builtin_checkpoint("fetch-pick-place", "diffusion")
    return [
        "eval",
        "--checkpoint",
        str(ck),
        "--normalization",
        str(tmp / "norm.npz"),
        "--episodes",
        "1",
    ]


def dataset_normalization_object(tmp):
    from tests.conftest import write_dppo_dataset

    d = write_dppo_dataset(tmp / "data", normalized=True)
    _object_npz(d / "normalization.npz", "obs_min")
    return [
        "pretrain",
        "--data",
        str(d),
        "--out",
        str(tmp / "out"),
        "--epochs",
        "1",
        "--no-progress",
    ]


def dataset_already_normalized(tmp):
    from tests.conftest import write_dppo_dataset

    d = write_dppo_dataset(tmp / "data", normalized=True)
    (d / "normalization.npz").unlink()
    return [
        "pretrain",
        "--data",
        str(d),
        "--out",
        str(tmp / "out"),
        "--epochs",
        "1",
        "--no-progress",
    ]


def raw_pickle_checkpoint(tmp):
    import pickle

    (tmp / "x.pt").write_bytes(pickle.dumps({"model": Evil()}))
    return ["info", str(tmp / "x.pt")]


def hdf5_zeroed(tmp):
    h5py = pytest.importorskip("h5py")
    p = tmp / "demo.hdf5"
    with h5py.File(p, "w") as f:
        for i in range(4):
            g = f.create_group(f"data/demo_{i}")
            for k, w in (
                ("robot0_eef_pos", 3),
                ("robot0_eef_quat", 4),
                ("robot0_gripper_qpos", 2),
                ("object", 10),
            ):
                g.create_dataset(f"obs/{k}", data=np.random.default_rng(i).normal(size=(400, w)))
            g.create_dataset("actions", data=np.zeros((400, 7)))
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 4096] = bytes(4096)  # 4 KiB zeroed inside
    p.write_bytes(bytes(data))
    return ["convert-robomimic", str(p), "--task", "lift", "--out", str(tmp / "out")]


def probe_out_is_file(tmp):
    (tmp / "f").write_text("x")
    return ["probe", "--task", "fetch-pick-place", "--out", str(tmp / "f"), "--n", "4"]


def demos_out_is_file(tmp):
    (tmp / "f").write_text("x")
    return ["demos", "--task", "fetch-pick-place", "--episodes", "1", "--out", str(tmp / "f")]


def garbage_evals(tmp):
    run = _run_folder(tmp)
    (run / "evals.csv").write_text("env_steps,success_rate\nabc,0.5\n")
    return ["report", str(run), "--out", str(tmp / "rep")]


def serve_port_out_of_range(tmp):
    return ["serve", "--task", "fetch-pick-place", "--port", "70000"]


def serve_port_in_use(tmp):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    serve_port_in_use.sock = s  # type: ignore[attr-defined]  # kept open for the call
    return ["serve", "--task", "fetch-pick-place", "--port", str(s.getsockname()[1])]


def probe_k_too_large(tmp):
    return [
        "probe",
        "--task",
        "fetch-pick-place",
        "--out",
        str(tmp / "p"),
        "--k",
        "100",
        "--n",
        "4",
    ]


def batch_size_zero(tmp):
    return [
        "train",
        "diffusion-fetch-pick-place-pss",
        "--sac.batch-size",
        "0",
        "--run-dir",
        str(tmp / "r"),
    ]


def report_window_zero(tmp):
    run = _run_folder(tmp)
    return ["report", str(run), "--out", str(tmp / "rep"), "--window", "0"]


def eval_n_envs_zero(tmp):
    return ["eval", "--task", "fetch-pick-place", "--episodes", "2", "--n-envs", "0"]


def unknown_preset(tmp):
    return ["train", "no-such-preset"]


def unknown_command(tmp):
    return ["tarin"]


def bad_flag_value(tmp):
    return ["probe", "--task", "fetch-pick-place", "--out", str(tmp / "p"), "--k", "abc"]


def misspelled_flag(tmp):
    return ["probe", "--task", "fetch-pick-place", "--out", str(tmp / "p"), "--kk", "4"]


TINY = [
    "--n-envs", "2", "--eval-every", "200", "--eval-episodes", "2", "--eval-n-envs", "2",
    "--warmup-steps", "4", "--sac.hidden", "16", "16", "--sac.batch-size", "16", "--probe-n", "4",
    "--replay-capacity", "2000", "--no-progress", "--device", "cpu",
]  # fmt: skip


def _snapshot(root: Path) -> dict[str, str]:
    import hashlib

    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "/"
        for p in sorted(root.rglob("*"))
    }


def _fetch_hash() -> str:
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    return load_generator(builtin_checkpoint("fetch-pick-place", "diffusion")).metadata[
        "checkpoint_hash"
    ]


def _basis_file(path: Path, poison: str | None = None) -> Path:
    """A well-formed basis.npz for the built-in Fetch base (D = 16), or one whose ``poison``
    array holds a NaN (which passes an orthonormality test: a NaN comparison is False)."""
    from pss.steering.basis import make_basis
    from pss.steering.probe import ResponseSpectrum

    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((16, 16)))
    lam = np.sort(rng.random(16))[::-1]
    spec = ResponseSpectrum(lam, q, (q * lam) @ q.T, 8, 0.05, _fetch_hash())
    make_basis(spec, 8).save(path)
    if poison:
        with np.load(path) as f:
            arrays = {k: f[k] for k in f.files}
        arrays[poison] = arrays[poison].astype(np.float64)
        arrays[poison].flat[0] = np.nan
        np.savez(path, **arrays)
    return path


def _train_new(tmp, *extra: str) -> list[str]:
    """``pss train`` of the tiny Fetch run into a new folder ``tmp/new`` with ``extra`` flags."""
    return ["train", "diffusion-fetch-pick-place-pss", *TINY, *extra, "--run-dir", str(tmp / "new")]


def _forged_npz(path: Path, member: str) -> Path:
    """An .npz whose ``member`` declares 1e11 float64 (745 GiB) over 16 bytes of data."""
    import io
    import zipfile

    from numpy.lib import format as npy

    buf = io.BytesIO()
    npy.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10**11,)})
    buf.write(b"\0" * 16)
    with zipfile.ZipFile(path, "a" if path.exists() else "w") as z:
        z.writestr(member, buf.getvalue())
    return path


def forged_npz_size(tmp):
    """A 256-byte basis file whose header declares 1e11 floats (745 GiB)."""
    return _train_new(tmp, "--basis-file", str(_forged_npz(tmp / "forged.npz", "V.npy")))


def nan_basis_file(tmp):
    bad = _basis_file(tmp / "nan.npz", poison="V")
    return _train_new(tmp, "--basis-file", str(bad))


def nan_spectrum_file(tmp):
    bad = _basis_file(tmp / "nan.npz", poison="eigenvalues")
    return _train_new(tmp, "--basis-file", str(bad))


def nan_basis_in_run(tmp):
    run = _run_folder(tmp)
    _basis_file(run / "basis.npz", poison="V")
    return [
        "train",
        "diffusion-fetch-pick-place-pss",
        *TINY,
        "--total-env-steps",
        "400",
        "--run-dir",
        str(run),
    ]


def k_above_d_new_folder(tmp):
    return _train_new(tmp, "--k", "99")


def k_above_d_estimate(tmp):
    return [
        "train",
        "diffusion-fetch-pick-place-pss",
        "--k",
        "99",
        "--estimate-only",
        "--run-dir",
        str(tmp / "new"),
    ]


def _demos(tmp, damage) -> list[str]:
    out = tmp / "demos"
    argv = [
        "demos",
        "--task",
        "fetch-pick-place",
        "--episodes",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    if "demos" not in SHARED:  # one real collection, copied by every demos row
        pristine = tmp / "pristine"
        assert main([*argv[:-2], str(pristine), "--no-progress"]) == 0
        SHARED["demos"] = pristine
    shutil.copytree(SHARED["demos"], out, dirs_exist_ok=True)
    damage(out / ".parts")
    return argv


def demos_line_not_an_object(tmp):
    def damage(parts):
        lines = (parts / "attempts.jsonl").read_text().splitlines()
        (parts / "attempts.jsonl").write_text("\n".join(["[1, 2]", *lines]) + "\n")

    return _demos(tmp, damage)


def demos_collection_truncated(tmp):
    return _demos(tmp, lambda parts: _truncate(parts / "collection.json", 20))


CASES = [
    ("replay.npz with object arrays", replay_object, "replay file"),
    ("truncated replay.npz", replay_truncated, "replay file"),
    ("basis.npz with object arrays", basis_object, "basis file"),
    ("truncated basis.npz", basis_truncated, "basis file"),
    ("truncated config.json", config_truncated, "config.json"),
    ("--normalization with object arrays", normalization_object, "normalization file"),
    ("dataset normalization.npz with object arrays", dataset_normalization_object, "object arrays"),
    (
        "normalized dataset without normalization.npz",
        dataset_already_normalized,
        "normalization.npz is missing",
    ),
    ("a raw-pickle .pt", raw_pickle_checkpoint, "checkpoint"),
    ("an HDF5 file with 4 KiB zeroed", hdf5_zeroed, "damaged"),
    ("probe --out is a file", probe_out_is_file, "field 'out'"),
    ("demos --out is a file", demos_out_is_file, "field 'out'"),
    ("a garbage evals.csv", garbage_evals, "evals.csv"),
    ("serve --port 70000", serve_port_out_of_range, "field 'port'"),
    ("serve on a port in use", serve_port_in_use, "cannot serve on"),
    ("probe --k 100", probe_k_too_large, "field 'k'"),
    ("train --sac.batch-size 0", batch_size_zero, "sac.batch_size"),
    ("report --window 0", report_window_zero, "field 'window'"),
    ("eval --n-envs 0", eval_n_envs_zero, "field 'n_envs'"),
    ("train with an unknown preset", unknown_preset, "unknown preset 'no-such-preset'"),
    ("an unknown command", unknown_command, "unknown command 'tarin'"),
    ("a flag value of the wrong type", bad_flag_value, "Error parsing --k"),
    ("a misspelled flag", misspelled_flag, "perhaps you meant --k"),
    ("an npz declaring more than it holds", forged_npz_size, "declares shape (100000000000,)"),
    ("a basis file with NaN vectors", nan_basis_file, "NaN or infinite values in ['V']"),
    (
        "a basis file with a NaN spectrum",
        nan_spectrum_file,
        "NaN or infinite values in ['eigenvalues']",
    ),
    ("a NaN basis copied into a run folder", nan_basis_in_run, "NaN or infinite"),
    ("--k above D for a new folder", k_above_d_new_folder, "field 'k' must be <="),
    ("--k above D with --estimate-only", k_above_d_estimate, "field 'k' must be <="),
    (
        "a demos log line that is not an object",
        demos_line_not_an_object,
        "line 1 is not an attempt record",
    ),
    ("a truncated demos collection.json", demos_collection_truncated, "collection record"),
]


@pytest.fixture(scope="module", autouse=True)
def small_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("base") / "run"
    argv = [
        "train",
        "diffusion-fetch-pick-place-pss",
        *TINY,
        "--total-env-steps",
        "200",
        "--run-dir",
        str(d),
    ]
    assert main(argv) == 0
    SHARED["run"] = d
    return d


@pytest.mark.parametrize("case,make,fragment", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_exit_2(case, make, fragment, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a default relative path lands inside the snapshot too
    argv = make(tmp_path)
    before = _snapshot(tmp_path)
    capsys.readouterr()
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (case, err)
    assert _snapshot(tmp_path) == before, case  # a refused command changes nothing on disk
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("pss: error: "), (case, err)
    assert fragment in lines[0], (case, lines[0])
    assert "Traceback" not in err and "this must never run" not in out + err
    assert "weights_only" not in err and "please file an issue" not in err


def test_a_repeated_evaluation_step_is_dropped_with_a_warning_naming_the_file(tmp_path):
    from pss.learning.run_folder import read_evals

    p = tmp_path / "evals.csv"
    p.write_text("env_steps,success_rate\n0,0.5\n0,0.5\n100,0.7\n")
    with pytest.warns(UserWarning, match=r"evals.csv' repeats evaluation step\(s\) \[0\]"):
        rows = read_evals(p)
    assert [r["env_steps"] for r in rows] == ["0", "100"]


def test_no_committed_evals_csv_repeats_a_step():
    root = Path(__file__).resolve().parents[1]
    bad = []
    for f in (root / "docs").rglob("evals.csv"):
        steps = [line.split(",")[0] for line in f.read_text().splitlines()[1:] if line]
        if len(steps) != len(set(steps)):
            bad.append(str(f.relative_to(root)))
    assert not bad, bad


@pytest.mark.parametrize("damage", ["a cut last line", "a damaged part"])
def test_a_demos_collection_cut_by_a_kill_resumes_and_redoes_only_what_was_lost(
    damage, tmp_path, capsys
):
    import hashlib

    argv = _demos(tmp_path, lambda parts: None)
    out = tmp_path / "demos"
    parts = out / ".parts"
    log = parts / "attempts.jsonl"
    for name in ("demos.json", "train.npz", "normalization.npz"):  # as if killed mid-collection
        (out / name).unlink()
    recs = [json.loads(x) for x in log.read_text().splitlines()]
    ok = [r for r in recs if r["success"]]
    if damage == "a cut last line":
        text = log.read_text()
        log.write_text(text[: len(text) - 7])  # the kill landed mid-line
        lost = recs[-1]["attempt"]
    else:
        lost = ok[0]["attempt"]
        _truncate(parts / f"attempt_{lost:06d}.npz")
    kept = [r for r in recs if r["attempt"] != lost]
    digest = {
        r["attempt"]: hashlib.sha256(
            (parts / f"attempt_{r['attempt']:06d}.npz").read_bytes()
        ).hexdigest()
        for r in kept
        if r["success"]
    }
    capsys.readouterr()
    assert main(argv) == 0, capsys.readouterr().err
    again = [json.loads(x) for x in log.read_text().splitlines()]  # every line whole again
    assert again[: len(kept)] == kept  # what survived the kill is kept as it was ...
    for a, h in digest.items():  # ... its parts untouched
        assert hashlib.sha256((parts / f"attempt_{a:06d}.npz").read_bytes()).hexdigest() == h
    assert len({r["attempt"] for r in again}) == len(again)
    done = json.loads((out / "demos.json").read_text())
    assert done["demonstrations"] == 2
    for r in again:
        if r["success"]:  # every logged success has a readable part
            with np.load(parts / f"attempt_{r['attempt']:06d}.npz") as f:
                assert len(f["actions"]) == r["length"]
    redone = again[len(kept) :]
    assert redone  # the lost attempt was collected again
    if damage == "a damaged part":
        assert sum(r["success"] for r in redone) == 1  # exactly the one lost demonstration


def test_sigterm_stops_a_standalone_train_with_one_line_and_no_worker_traceback(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    run = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "pss.cli", "train", "diffusion-fetch-pick-place-pss", *TINY,
         "--total-env-steps", "20000", "--run-dir", str(run)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.time() + 120
    while not (run / "evals.csv").exists() and time.time() < deadline and p.poll() is None:
        time.sleep(0.2)
    time.sleep(1.0)  # mid-training, its env workers busy
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=90)
    assert p.returncode == 143, err
    lines = [x for x in err.splitlines() if x.strip()]
    assert lines == ["pss: stopped by SIGTERM; rerun the same command to resume"], err


def test_a_forged_member_without_the_npy_suffix_is_checked_too(tmp_path):
    """numpy loads any member that starts with the .npy magic, whatever its name."""
    import zipfile

    from pss.errors import PSSError
    from pss.utils.common import load_npz

    with zipfile.ZipFile(tmp_path / "f.npz", "w") as z:
        z.writestr("notes.txt", b"not an array")  # skipped, and the next member still checked
    _forged_npz(tmp_path / "f.npz", "V")
    with pytest.raises(PSSError, match=r"declares shape \(100000000000,\)"):
        load_npz(tmp_path / "f.npz", "basis file")
