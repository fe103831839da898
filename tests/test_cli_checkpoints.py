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
        "garbage": (os.urandom(300), "is not a torch checkpoint"),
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
