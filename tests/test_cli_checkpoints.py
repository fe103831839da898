"""Files a user received: a checkpoint carrying pickled code, and corrupt, empty or truncated
files each give one line naming the file and what was expected (no torch internals)."""

import os

import pytest
import torch

from pss.cli import main
from pss.generators.zoo import bases_dir


class Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > pwned.txt",))


def _files(tmp_path):
    good = (bases_dir() / "fetch-pick-place_diffusion.pt").read_bytes()
    files = {
        "empty": (b"", "is empty (0 bytes); expected a file written by torch.save"),
        "truncated": (good[: len(good) // 2], "is truncated or corrupt"),
        "garbage": (b"this is not a checkpoint\n" * 20, "is not a torch checkpoint"),
    }
    out = {}
    for name, (data, msg) in files.items():
        p = tmp_path / f"{name}.pt"
        p.write_bytes(data)
        out[name] = (p, msg)
    p = tmp_path / "pickled.pt"
    torch.save({"format": "pss-generator", "ema": Evil()}, p)
    out["pickled"] = (p, "holds pickled Python objects (posix.system)")
    return out


@pytest.mark.parametrize("command", ["info", "probe", "eval"])
def test_bad_checkpoints_give_one_line(command, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name, (path, msg) in _files(tmp_path).items():
        args = {
            "info": ["info", str(path)],
            "probe": [
                "probe",
                "--checkpoint",
                str(path),
                "--task",
                "fetch-pick-place",
                "--out",
                str(tmp_path / "p"),
            ],
            "eval": [
                "eval",
                "--checkpoint",
                str(path),
                "--task",
                "fetch-pick-place",
                "--episodes",
                "1",
            ],
        }[command]
        assert main(args) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("pss: error: checkpoint"), (name, err)
        assert msg in err, (name, err)
        for leak in ("weights_only", "Traceback", "PytorchStreamReader", "WeightsUnpickler"):
            assert leak not in err, (name, err)
    assert not (tmp_path / "pwned.txt").exists()  # the pickled command never ran


def test_any_damaged_bytes_give_one_line(tmp_path):
    """Whatever a damaged file holds, the loader answers with one CheckpointError line."""
    import numpy as np

    from pss.utils.checkpoint import CheckpointError, safe_torch_load

    rng = np.random.default_rng(0)
    good = (bases_dir() / "fetch-pick-place_diffusion.pt").read_bytes()
    for i in range(150):
        p = tmp_path / f"bad{i}.pt"
        if i % 3 == 0:
            data = rng.bytes(int(rng.integers(1, 2000)))
        elif i % 3 == 1:
            data = good[: int(rng.integers(1, len(good) - 1))]
        else:  # a flipped region inside a real checkpoint
            b = bytearray(good)
            j = int(rng.integers(0, len(b) - 64))
            b[j : j + 64] = rng.bytes(64)
            data = bytes(b)
        p.write_bytes(data)
        if i % 3 in (0, 1):  # random bytes and truncated files can never load
            with pytest.raises(CheckpointError) as e:
                safe_torch_load(p)
            assert "\n" not in str(e.value)
        else:  # a flipped region may land in the padding; if it does not, one line
            try:
                safe_torch_load(p)
            except CheckpointError as e:
                assert "\n" not in str(e)


def test_a_reader_that_leaves_early_gets_no_traceback():
    """`pss info --json | head`: the pipe closes before pss writes; exit 0, nothing on stderr."""
    import subprocess
    import sys

    from pss.generators.zoo import builtin_checkpoint

    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pss.cli",
            "info",
            str(builtin_checkpoint("fetch-pick-place", "diffusion")),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    p.stdout.close()  # the reader is gone before the first byte
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
