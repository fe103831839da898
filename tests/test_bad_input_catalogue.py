"""The generated bad-input catalogue (docs/security.md): every numeric option of every command
fed a value outside the range its --help states, and every output-folder option of every command
pointed at a file, under a file, and where no folder can be made. Each row asserts exit 2, one
line naming the field, no traceback, and unchanged bytes where it was pointed. Rows run in the
process (the checks come before any work), so the catalogue grows with the configs by itself."""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
from pathlib import Path

import pytest

from pss.cli import COMMANDS, main
from pss.utils.fields import ranges

# the arguments each command needs to parse at all (never read: the checks refuse first)
REQUIRED: dict[str, list[str]] = {
    "demo": [],
    "demos": ["--task", "fetch-pick-place", "--out", "OUT"],
    "convert-robomimic": ["missing.hdf5", "--task", "lift", "--out", "OUT"],
    "pretrain": ["--data", "DATA", "--out", "OUT"],
    "info": ["missing.pt"],
    "eval": [],
    "probe": ["--task", "fetch-pick-place", "--out", "OUT"],
    "train diffusion-fetch-pick-place-pss": [],
    "sweep": ["fetch-smoke"],
    "report": [],
    "robot train": [],
    "robot deploy": ["--base"],
    "robot report": ["SESSION"],
    "serve": [],
}


def _config_type(command: str) -> type:
    name, *sub = command.split()
    if name == "train":
        from pss.learning.config import TrainConfig

        return TrainConfig
    if name == "robot":
        from pss.robot import commands as rc

        return {"train": rc.RobotTrainArgs, "deploy": rc.RobotDeployArgs, "report": None}[
            sub[0]
        ] or importlib.import_module("pss.robot.timing").RobotReportArgs
    module, attr = COMMANDS[name].config.split(":")
    return getattr(importlib.import_module(module), attr)


def _numeric_rows() -> list[tuple[str, str, float]]:
    rows = []
    for command in REQUIRED:
        for path, r in ranges(_config_type(command)).items():
            rows += [(command, path, v) for v in r.outside()]
    return rows


NUMERIC = _numeric_rows()


def test_a_range_accepts_its_boundaries_and_refuses_what_lies_past_them():
    from pss.utils.fields import Range

    r = Range(ge=1, le=5)
    assert r.ok(1) and r.ok(5) and r.ok(3.5) and not r.ok(0.999) and not r.ok(5.001)
    r = Range(gt=0, lt=1)
    assert r.ok(1e-9) and r.ok(0.999) and not r.ok(0) and not r.ok(1)
    for bad in (float("nan"), float("inf"), -float("inf"), True, "3"):
        assert not Range(ge=0).ok(bad)
    assert Range(ge=0).text() == ">= 0" and Range(gt=0, le=1).text() == "in (0, 1]"
    assert Range(ge=0, lt=1).outside() == [-1, 1] and Range(gt=0).outside() == [0]


def test_every_ranged_option_states_its_range_in_help(capsys):
    import re

    for command in ("train diffusion-fetch-pick-place-pss", "robot train", "serve", "probe"):
        assert main([*command.split(), "--help"]) == 0
        text = re.sub(r"[\s│]+", " ", capsys.readouterr().out)
        for path, r in ranges(_config_type(command)).items():
            if "." in path or path in ("hidden", "abort"):  # nested and tuple options: below
                continue
            # the hint within this option's own entry, before the next option's flag
            entry = r"(?:(?! --[a-z][a-z0-9.-]* [A-Z{]).)*?"
            hint = re.escape(_flag(path)) + " " + entry + "accepts " + re.escape(r.text()) + r"\)"
            assert re.search(hint, text), (command, path)


def _snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "/"
        for p in sorted(root.rglob("*"))
    }


def _flag(path: str) -> str:
    return "--" + path.replace("_", "-")


def _run(argv: list[str], capsys) -> tuple[int, str]:
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, err


def test_the_catalogue_covers_every_command_and_its_ranged_options():
    assert set(c.split()[0] for c in REQUIRED) == set(COMMANDS)
    per_command = {c: sum(1 for row in NUMERIC if row[0] == c) for c in REQUIRED}
    assert all(
        n > 0 for c, n in per_command.items() if c not in ("info", "report", "robot report")
    ), per_command
    assert len(NUMERIC) >= 100  # every numeric option states its range


@pytest.mark.parametrize("command,field,value", NUMERIC, ids=[f"{c}:{f}" for c, f, _ in NUMERIC])
def test_a_value_outside_the_stated_range_is_refused_in_one_line(
    command, field, value, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "keep.txt").write_text("written before")
    before = _snapshot(tmp_path)
    cfg_type = _config_type(command)
    hints_int = _is_int(cfg_type, field)
    v = str(int(value)) if hints_int else repr(float(value))
    argv = [*command.split(), *REQUIRED[command], _flag(field), v]
    rc, err = _run(argv, capsys)
    assert rc == 2, (argv, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pss: error: "), err
    assert f"field '{field}'" in lines[0] and "Traceback" not in err
    assert _snapshot(tmp_path) == before  # nothing written, nothing lost


def _is_int(cls: type, path: str) -> bool:
    import typing

    *parents, leaf = path.split(".")
    for p in parents:
        cls = typing.get_type_hints(cls)[p]
    t = typing.get_type_hints(cls)[leaf]
    return "int" in str(t) and "float" not in str(t)


# ------------------------------------------------------------------------------ output folders
OUTPUTS = [
    ("train diffusion-fetch-pick-place-pss", "--run-dir", "run_dir"),
    ("robot train", "--run-dir", "run_dir"),
    ("robot deploy --base", "--out", "out"),
    ("robot report SESSION", "--out", "out"),
    ("sweep fetch-smoke", "--out", "out"),
    ("pretrain --data DATA", "--out", "out"),
    ("probe --task fetch-pick-place", "--out", "out"),
    ("demos --task fetch-pick-place", "--out", "out"),
    ("report", "--out", "out"),
    ("convert-robomimic missing.hdf5 --task lift", "--out", "out"),
]
KINDS = ("a file", "under a file", "uncreatable")


def _bad_path(kind: str, tmp: Path) -> str:
    f = tmp / "a-file.txt"
    f.write_text("a user's file")
    if kind == "a file":
        return str(f)
    if kind == "under a file":
        return str(f / "run")
    return "/proc/pss-catalogue/run"  # no folder can be made in /proc, not even by root


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    "command,flag,field",
    OUTPUTS,
    ids=[
        c.split()[0] + (" " + c.split()[1] if c.startswith("robot") else "") for c, _, _ in OUTPUTS
    ],
)
def test_an_output_folder_that_cannot_be_one_is_refused_before_any_work(
    command, flag, field, kind, tmp_path, monkeypatch, capsys
):
    if kind == "uncreatable" and not Path("/proc").is_dir():
        pytest.skip("needs /proc (Linux) for a folder no one can create")
    monkeypatch.chdir(tmp_path)
    if command.startswith("pretrain"):
        from tests.conftest import write_dppo_dataset

        write_dppo_dataset(tmp_path / "DATA")
    if command.startswith("robot report"):
        (tmp_path / "SESSION").mkdir()
    if command == "report":
        command = f"report {_a_run(tmp_path)}"
    bad = _bad_path(kind, tmp_path)
    before = _snapshot(tmp_path)
    rc, err = _run([*command.split(), flag, bad], capsys)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"field '{field}'" in lines[0] and "Traceback" not in err, err
    assert _snapshot(tmp_path) == before


def _a_run(tmp: Path) -> Path:
    """A folder ``pss report`` accepts as a run (config.json and evals.csv)."""
    from pss.learning.config import TrainConfig
    from pss.utils.common import write_json

    run = tmp / "runs" / "r-s0"
    run.mkdir(parents=True)
    cfg = dataclasses.asdict(TrainConfig(task="fetch-pick-place"))
    write_json(run / "config.json", {"train": cfg, "checkpoint_hash": "x"})
    (run / "evals.csv").write_text(
        "env_steps,success_rate,n_episodes,ci_low,ci_high,wall_s,mean_length\n0,0.5,4,0.1,0.9,1,10\n"
    )
    return run
