"""`pss sweep`: named sweeps, a local pool that survives a kill, a local Ray instance, reuse of
identical runs, and one-line errors for bad input."""

import contextlib
import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pss.cli import main
from pss.errors import PSSError
from pss.experiments.sweep import SweepArgs, run_sweep
from pss.experiments.sweeps import SWEEPS, sweep

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")
ROOT = Path(__file__).resolve().parents[2]


def test_named_sweeps_list_the_papers_experiments():
    main_runs = {r.preset for r in sweep("paper-main").runs}
    assert (
        len(main_runs) == 12
        and "flow-square-pss" in main_runs
        and "diffusion-lift-full" in main_runs
    )
    assert [r.overrides["basis"] for r in sweep("paper-basis").runs] == ["top", "random", "least"]
    assert [r.overrides["k"] for r in sweep("paper-k").runs] == [2, 4, 8, 16, 28]
    assert [r.overrides["k"] for r in sweep("fetch-k").runs] == [2, 4, 8, 16]
    for name in ("fetch-main", "fetch-basis", "fetch-k", "can-main"):
        for rid, _, seed, cfg in SWEEPS[name].configs():
            # at least 10 evaluations after the first, so the curve metrics mean something
            assert cfg.total_env_steps // cfg.eval_every >= 10, rid
            assert cfg.seed == seed and cfg.eval_base
    for name, family in (("can-cpu", "diffusion"), ("can-flow-cpu", "flow")):
        for rid, _, _, cfg in SWEEPS[name].configs():  # the Can sweeps sized for this CPU
            assert cfg.total_env_steps // cfg.eval_every >= 8 and cfg.eval_episodes >= 50, rid
            assert cfg.task == "robomimic-can" and cfg.family == family and cfg.eval_base, rid
        runs = SWEEPS[name].runs  # each run's preset is its own mode's
        assert [(r.name, r.preset) for r in runs] == [
            (m, f"{family}-can-{m}-cpu") for m in ("full", "pss")
        ]
    # the flow sweep is can-cpu on the other family: the same sizes, seeds and evaluation
    assert [r.overrides for r in SWEEPS["can-flow-cpu"].runs] == [
        r.overrides for r in SWEEPS["can-cpu"].runs
    ]
    assert SWEEPS["can-flow-cpu"].seeds == SWEEPS["can-cpu"].seeds == (0, 1, 2)
    assert sweep("fetch-main").seeds == tuple(range(10))
    assert sweep("fetch-k").seeds == sweep("fetch-basis").seeds == tuple(range(5))
    assert all(cfg.time_limit_terminal for *_, cfg in SWEEPS["fetch-timelimit"].configs())
    ids = [rid for rid, *_ in sweep("fetch-main").configs((0, 1, 2))]
    assert ids == [
        "full-s0",
        "pss-top-k8-s0",
        "full-s1",
        "pss-top-k8-s1",
        "full-s2",
        "pss-top-k8-s2",
    ]


def test_sweep_help_lists_every_named_sweep(capsys):
    # the list is computed from the registry: a sweep added later shows in --help too
    assert main(["sweep", "--help"]) == 0
    out = " ".join(re.sub(r"[│╭╮╰╯─]", " ", capsys.readouterr().out).split())
    assert ", ".join(SWEEPS) in out.replace("- ", "-")  # a name wrapped at its hyphen


def test_unknown_sweep_and_conflicting_definitions_give_one_line(tmp_path, capsys):
    assert main(["sweep", "fetch-mian", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown sweep 'fetch-mian'; known sweeps: paper-main" in err
    out = tmp_path / "s"
    from pss.experiments.sweep import prepare_folder

    prepare_folder(sweep("fetch-main"), (0,), out)
    with pytest.raises(PSSError, match="holds sweep 'fetch-main', not 'fetch-k'"):
        prepare_folder(sweep("fetch-k"), (0,), out)
    defn = json.loads((out / "sweep.json").read_text())
    k0 = defn["runs"][0]["train"]["k"]
    defn["runs"][0]["train"]["k"] = 3  # the same sweep name, another definition
    (out / "sweep.json").write_text(json.dumps(defn))
    with pytest.raises(PSSError, match=r"different definition of \['full-s0'\]"):
        prepare_folder(sweep("fetch-main"), (0,), out)
    # a folder written before a field existed (here SACConfig.compile) is the same definition:
    # the missing field takes its default; a changed value of an old field still clashes
    defn["runs"][0]["train"]["k"] = k0
    for r in defn["runs"]:
        del r["train"]["sac"]["compile"]
        del r["train"]["estimate_only"]
    (out / "sweep.json").write_text(json.dumps(defn))
    prepare_folder(sweep("fetch-main"), (0,), out)
    defn["runs"][1]["train"]["sac"]["tau"] = 0.01
    (out / "sweep.json").write_text(json.dumps(defn))
    with pytest.raises(PSSError, match=r"different definition of \['pss-top-k8-s0'\]"):
        prepare_folder(sweep("fetch-main"), (0,), out)
    # a missing field is its default, not a wildcard: an old run at the default eval_every
    # (48000) is not the sweep's run at 3000
    defn["runs"][1]["train"]["sac"]["tau"] = 0.005
    del defn["runs"][0]["train"]["eval_every"]
    (out / "sweep.json").write_text(json.dumps(defn))
    with pytest.raises(PSSError, match=r"different definition of \['full-s0'\]"):
        prepare_folder(sweep("fetch-main"), (0,), out)
    # the same sweep with more seeds extends the folder
    prepare_folder(sweep("fetch-basis"), (0,), tmp_path / "b")
    prepare_folder(sweep("fetch-basis"), (1,), tmp_path / "b")
    assert json.loads((tmp_path / "b" / "sweep.json").read_text())["seeds"] == [0, 1]


def test_a_run_begun_before_a_field_existed_resumes_and_is_reused(tmp_path):
    import copy
    import dataclasses

    from pss.experiments.sweep import find_reusable, prepare_folder
    from pss.learning.presets import preset
    from pss.learning.run_folder import check_resume
    from pss.utils.common import dumps

    now = {
        "train": dataclasses.asdict(preset("diffusion-fetch-pick-place-pss")),
        "checkpoint_hash": "h",
    }
    old = json.loads(dumps(now))
    del old["train"]["sac"]["compile"], old["train"]["estimate_only"]
    check_resume(old, now)  # fields added since take their defaults
    old["train"]["eval_every"] += 1
    with pytest.raises(PSSError, match=r"different \['eval_every'\]"):
        check_resume(old, now)
    run = prepare_folder(sweep("fetch-main"), (0,), tmp_path / "b")["runs"][1]
    # the sweep's own definition, written before the fields existed, is the same sweep
    defn = json.loads((tmp_path / "b" / "sweep.json").read_text())
    for r in defn["runs"]:
        del r["train"]["estimate_only"], r["train"]["server"]
    (tmp_path / "b" / "sweep.json").write_text(json.dumps(defn))
    prepare_folder(sweep("fetch-main"), (0,), tmp_path / "b")
    src = tmp_path / "a" / run["id"]
    src.mkdir(parents=True)
    (src / "done.json").write_text("{}")
    rec = copy.deepcopy(run["train"])
    del rec["sac"]["compile"], rec["estimate_only"]
    (src / "config.json").write_text(json.dumps({"train": rec}))
    assert find_reusable(tmp_path / "b", run) == src
    rec["sac"]["tau"] = 0.01
    (src / "config.json").write_text(json.dumps({"train": rec}))
    assert find_reusable(tmp_path / "b", run) is None


def _evals(path):
    return [int(r["env_steps"]) for r in csv.DictReader(open(path))]


def test_a_killed_sweep_resumes_without_redoing_finished_runs(tmp_path):
    out = tmp_path / "smoke"
    cmd = [
        sys.executable,
        "-m",
        "pss.cli",
        "sweep",
        "fetch-smoke",
        "--workers",
        "1",
        "--out",
        str(out),
        "--no-progress",
    ]
    p = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    second = out / "pss-top-k8-s0"
    deadline = time.time() + 240
    while time.time() < deadline:  # kill once the second run has a checkpoint but is not done
        if (second / "checkpoints" / "latest.pt").exists() and not (second / "done.json").exists():
            break
        if p.poll() is not None:
            pytest.fail("the sweep finished before it could be killed")
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)  # the sweep dies abruptly; its run follows it (PDEATHSIG)
    p.wait()
    time.sleep(1.0)
    first_done = (out / "full-s0" / "done.json").stat().st_mtime
    status = json.loads((out / "status.json").read_text())
    assert status["full-s0"]["state"] == "done" and status["pss-top-k8-s0"]["state"] == "running"
    rows_before = _evals(second / "evals.csv")
    assert 1 <= len(rows_before) < 3
    final = run_sweep(SweepArgs("fetch-smoke", workers=1, out=out, progress=False))
    assert {k: v["state"] for k, v in final.items()} == {"full-s0": "done", "pss-top-k8-s0": "done"}
    assert (out / "full-s0" / "done.json").stat().st_mtime == first_done  # not redone
    assert final["full-s0"]["attempts"] == 1 and final["pss-top-k8-s0"]["attempts"] == 2
    assert _evals(second / "evals.csv")[: len(rows_before)] == rows_before
    assert len(_evals(second / "evals.csv")) == 3
    events = [json.loads(x)["event"] for x in open(second / "metrics.jsonl")]
    assert "resume" in events  # it continued from its checkpoint, not from scratch
    # a third run of the command has nothing left to do
    again = run_sweep(SweepArgs("fetch-smoke", workers=1, out=out, progress=False))
    assert again["pss-top-k8-s0"]["attempts"] == 2


def _processes_mentioning(text: str) -> list[int]:
    """Live processes whose command line holds ``text`` (runs and their env workers)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split(") ")[-1][:1]
        except OSError:
            continue
        if text in cmd and state != "Z":
            pids.append(int(d.name))
    return pids


def _kill_the_sweep(p: subprocess.Popen, out: Path) -> bytes:
    """Kill the sweep ``p`` and every process mentioning ``out``; its stderr (if piped)."""
    for pid in [p.pid, *_processes_mentioning(str(out))]:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return p.communicate()[1] or b""


def _wait_until_training(p: subprocess.Popen, out: Path, runs: tuple[str, ...]) -> None:
    """Return once every run of the sweep ``p`` is training past its first checkpoint."""
    deadline = time.time() + 300
    while not all((out / rid / "checkpoints" / "latest.pt").exists() for rid in runs):
        if p.poll() is not None:
            pytest.fail("the sweep ended before it could be stopped")
        if time.time() > deadline:
            err = _kill_the_sweep(p, out)
            msg = "the runs reached no checkpoint in 300 s; "
            pytest.fail(msg + _what_the_sweep_left(out, err))
        time.sleep(0.05)
    time.sleep(1.0)


def _nothing_left_running(out: Path, timeout: float = 10.0) -> bool:
    """Within ``timeout`` s, no live process (run or env worker) mentions the sweep folder."""
    deadline = time.time() + timeout
    while _processes_mentioning(str(out)) and time.time() < deadline:
        time.sleep(0.1)
    return _processes_mentioning(str(out)) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_background_sweep_killed_with_9_leaves_no_orphan_and_no_duplicate_row(tmp_path):
    """Started as `&` starts it (SIGINT ignored, inherited by its children), then kill -9: the
    runs must die with it at once (not train on while a rerun starts), and the rerun must resume
    them without repeating an evaluation row. The runs are long (4,000 env steps): an orphan
    would still be running when the test looks."""
    out = tmp_path / "bg"
    cmd = [
        sys.executable,
        "-m",
        "pss.cli",
        "sweep",
        "fetch-smoke-long",
        "--workers",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    runs = ("full-s0", "pss-top-k8-s0")

    def like_a_background_job():  # what a non-interactive shell does for `cmd &`
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGQUIT, signal.SIG_IGN)

    p = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        preexec_fn=like_a_background_job,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _wait_until_training(p, out, runs)
    children = [x for x in _processes_mentioning(str(out)) if x != p.pid]
    assert len(children) >= 2  # the two runs (and their env workers)
    p.send_signal(signal.SIGKILL)  # only the sweep: its runs are in their own sessions
    p.wait()
    assert _nothing_left_running(out)  # nothing left running ...
    assert not any(
        (out / rid / "done.json").exists() for rid in runs
    )  # ... and they had not finished
    for rid in runs:  # each stopped cleanly: one interruption line, no shutdown traceback
        log = (out / rid / "log.txt").read_text()
        assert "pss: interrupted" in log and "Traceback" not in log, log
    final = run_sweep(SweepArgs("fetch-smoke-long", workers=2, out=out, progress=False))
    assert {k: v["state"] for k, v in final.items()} == {rid: "done" for rid in runs}
    for rid in runs:
        assert final[rid]["attempts"] == 2
        steps = _evals(out / rid / "evals.csv")
        assert len(steps) == len(set(steps)) == 3, (rid, steps)
        events = [json.loads(x)["event"] for x in open(out / rid / "metrics.jsonl")]
        assert events.count("resume") == 1  # continued from its checkpoint, not from scratch


def _what_the_sweep_left(out: Path, err: bytes) -> str:
    """The sweep's status, stderr and each run's log tail: the message of a failed check."""
    logs = {
        d.name: (d / "log.txt").read_text()[-800:]
        for d in out.glob("*/")
        if (d / "log.txt").exists()
    }
    status = (out / "status.json").read_text() if (out / "status.json").exists() else "none"
    return f"status: {status}\nsweep stderr: {err.decode()[-1500:]}\nrun logs: {logs}"


def _wait_for_the_stop(p: subprocess.Popen, out: Path, timeout: float = 120.0) -> bytes:
    """The stopped sweep's stderr, once it exits; a failure naming what it left if it does not."""
    try:
        return p.communicate(timeout=timeout)[1]
    except subprocess.TimeoutExpired:
        err = _kill_the_sweep(p, out)
        pytest.fail(
            f"the sweep had not exited {timeout:.0f} s after the stop; "
            + _what_the_sweep_left(out, err)
        )


def _assert_each_run_was_stopped_cleanly(out: Path, runs: tuple[str, ...], err: bytes) -> None:
    """Each run is marked killed and wrote one interruption line; no traceback anywhere."""
    status = json.loads((out / "status.json").read_text())
    assert {status[rid]["state"] for rid in runs} == {"killed"}, _what_the_sweep_left(out, err)
    for rid in runs:
        log = (out / rid / "log.txt").read_text()
        assert log.count("pss: interrupted") == 1 and "Traceback" not in log, log
    assert b"Traceback" not in err, err.decode()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_on_a_sweep_stops_its_runs_and_their_workers_cleanly(tmp_path):
    """Ctrl-C reaches the sweep; the sweep forwards it to each run's process group (the run and
    its env workers). The workers leave the stop to their run, which ends them at once, writes
    one interruption line and no traceback, and leaves nothing running."""
    out = tmp_path / "ctrl-c"
    cmd = [sys.executable, "-m", "pss.cli", "sweep", "fetch-smoke-long", "--workers", "2"]

    def like_a_foreground_job():
        # a terminal's foreground job takes Ctrl-C at its default, whatever this test runner
        # inherited: under `nohup make test &` pytest ignores SIGINT, and a sweep started with
        # that inheritance is rightly a background one that keeps ignoring it
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    p = subprocess.Popen(
        [*cmd, "--out", str(out), "--no-progress"],
        cwd=tmp_path,
        start_new_session=True,  # its own process group, as a terminal's foreground job
        preexec_fn=like_a_foreground_job,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    runs = ("full-s0", "pss-top-k8-s0")
    _wait_until_training(p, out, runs)
    os.killpg(p.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
    err = _wait_for_the_stop(p, out)
    assert p.returncode != 0, _what_the_sweep_left(out, err)
    assert _nothing_left_running(out), _what_the_sweep_left(out, err)  # no run, no env worker
    _assert_each_run_was_stopped_cleanly(out, runs, err)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_on_a_background_sweep_stops_its_runs_before_it_exits(tmp_path):
    """A background sweep (SIGINT ignored, as `&` leaves it) stopped with `kill`: it must not end
    before its runs (a prompt rerun would find their folders in use), but stop them like a
    Ctrl-C, wait for them, mark them killed and exit 130."""
    out = tmp_path / "term"
    cmd = [sys.executable, "-m", "pss.cli", "sweep", "fetch-smoke-long", "--workers", "2"]

    def like_a_background_job():
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    p = subprocess.Popen(
        [*cmd, "--out", str(out), "--no-progress"],
        cwd=tmp_path,
        preexec_fn=like_a_background_job,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    runs = ("full-s0", "pss-top-k8-s0")
    _wait_until_training(p, out, runs)
    p.send_signal(signal.SIGTERM)  # the sweep only, as `kill PID` does
    err = _wait_for_the_stop(p, out)
    # the runs were gone when the sweep exited, not merely soon after
    assert _processes_mentioning(str(out)) == []
    assert p.returncode == 130, err.decode()
    _assert_each_run_was_stopped_cleanly(out, runs, err)


def test_identical_runs_are_reused_from_a_sibling_sweep(tmp_path, monkeypatch):
    import dataclasses

    import pss.experiments.sweeps as sweeps

    base = sweep("fetch-smoke")
    wider = dataclasses.replace(
        base,
        name="fetch-smoke-wider",
        runs=base.runs[1:]
        + (
            dataclasses.replace(
                base.runs[1], name="pss-top-k4", overrides={**base.runs[1].overrides, "k": 4}
            ),
        ),
    )
    monkeypatch.setitem(sweeps.SWEEPS, wider.name, wider)
    run_sweep(SweepArgs("fetch-smoke", workers=2, out=tmp_path / "a", progress=False))
    st = run_sweep(SweepArgs("fetch-smoke-wider", workers=2, out=tmp_path / "b", progress=False))
    assert st["pss-top-k8-s0"]["reused_from"] == str(tmp_path / "a" / "pss-top-k8-s0")
    assert "reused_from" not in st["pss-top-k4-s0"] and st["pss-top-k4-s0"]["state"] == "done"
    assert (tmp_path / "b" / "pss-top-k8-s0" / "evals.csv").read_text() == (
        tmp_path / "a" / "pss-top-k8-s0" / "evals.csv"
    ).read_text()


def test_runs_picks_one_arm_and_the_rest_stay_pending(tmp_path, capsys, monkeypatch):
    import dataclasses

    import pss.experiments.sweeps as sweeps

    base = sweep("fetch-smoke")  # runs: full, pss-top-k8
    k4 = dataclasses.replace(
        base.runs[1], name="pss-top-k8-k4", overrides={**base.runs[1].overrides, "k": 4}
    )  # a name that extends the picked one's: picked by name, not by prefix
    three = dataclasses.replace(base, name="fetch-smoke-three", runs=base.runs + (k4,))
    monkeypatch.setitem(sweeps.SWEEPS, three.name, three)
    # a sibling folder has full-s0 finished: the picked sweep still reuses it
    run_sweep(SweepArgs("fetch-smoke", runs=("full",), workers=1, out=tmp_path / "a",
                        progress=False))  # fmt: skip
    out = tmp_path / "b"
    st = run_sweep(SweepArgs(three.name, runs=("pss-top-k8",), workers=1, out=out,
                             progress=False))  # fmt: skip
    assert list(st) == ["pss-top-k8-s0"] and st["pss-top-k8-s0"]["state"] == "done"
    board = json.loads((out / "status.json").read_text())
    assert (
        board["pss-top-k8-k4-s0"]["state"] == "pending" and not (out / "pss-top-k8-k4-s0").exists()
    )
    assert board["full-s0"]["reused_from"] == str(tmp_path / "a" / "full-s0")
    # the command names what it left out; rerun, the finished arm is kept as it is
    before = (out / "pss-top-k8-s0" / "evals.csv").read_text()
    capsys.readouterr()
    assert (
        main(["sweep", three.name, "--runs", "pss-top-k8", "--out", str(out), "--no-progress"]) == 0
    )
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed == [
        "pss-top-k8-s0: done",
        "2 run(s) not selected (--runs): full-s0, pss-top-k8-k4-s0",
    ]
    assert (out / "pss-top-k8-s0" / "evals.csv").read_text() == before
    # a name the sweep does not have: one line naming the field and the names it has
    assert main(["sweep", three.name, "--runs", "pss-k8", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        "pss: error: field 'runs' must name runs of sweep fetch-smoke-three "
        "(full, pss-top-k8, pss-top-k8-k4), got pss-k8"
    )


def test_the_runs_of_a_sweep_evaluate_their_shared_base_once(tmp_path, monkeypatch):
    import dataclasses

    import pss.experiments.sweeps as sweeps

    base = sweep("fetch-smoke")
    with_base = dataclasses.replace(
        base,
        name="fetch-smoke-base",
        runs=tuple(
            dataclasses.replace(r, overrides={**r.overrides, "eval_base": True}) for r in base.runs
        ),
    )
    monkeypatch.setitem(sweeps.SWEEPS, with_base.name, with_base)
    out = tmp_path / "s"
    st = run_sweep(SweepArgs(with_base.name, workers=2, out=out, progress=False))
    assert {v["state"] for v in st.values()} == {"done"}
    full, pss = (json.loads((out / r / "base_eval.json").read_text()) for r in st)
    # one run evaluated, the other copied
    assert full == pss and full["computed_in"] in {f"s/{r}" for r in st}
    assert len(list((out / "base-evals").glob("*/base_eval.json"))) == 1


def test_a_failing_run_is_reported_and_the_rest_go_on(tmp_path, monkeypatch):
    import dataclasses

    import pss.experiments.sweeps as sweeps

    base = sweep("fetch-smoke")
    broken = dataclasses.replace(
        base,
        name="fetch-smoke-broken",
        runs=(
            dataclasses.replace(
                base.runs[0], overrides={**base.runs[0].overrides, "checkpoint": "/nonexistent.pt"}
            ),
            base.runs[1],
        ),
    )
    monkeypatch.setitem(sweeps.SWEEPS, broken.name, broken)
    st = run_sweep(SweepArgs("fetch-smoke-broken", workers=2, out=tmp_path / "s", progress=False))
    assert st["full-s0"]["state"] == "failed" and "nonexistent.pt" in st["full-s0"]["error"]
    assert st["pss-top-k8-s0"]["state"] == "done"


def test_an_unreachable_ray_address_gives_one_line(tmp_path, capsys):
    pytest.importorskip("ray", reason="needs the ray extra")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once the socket closes
    t0 = time.time()
    rc = main(
        [
            "sweep",
            "fetch-smoke",
            "--ray-address",
            f"127.0.0.1:{port}",
            "--out",
            str(tmp_path / "r"),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "cannot reach a Ray cluster at" in err
    assert time.time() - t0 < 30


@pytest.mark.slow
def test_the_sweep_runs_on_a_local_ray_instance(tmp_path, monkeypatch):
    pytest.importorskip("ray", reason="needs the ray extra")
    ray_bin = Path(sys.executable).with_name("ray")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # a cluster as Ray starts it by default: token authentication on, the token shared with
    # the driver through the environment
    token = os.urandom(16).hex()
    monkeypatch.setenv("RAY_AUTH_TOKEN", token)
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": token}
    start = [
        str(ray_bin),
        "start",
        "--head",
        f"--port={port}",
        "--num-cpus=2",
        "--include-dashboard=false",
        "--disable-usage-stats",
    ]
    r = subprocess.run(start, capture_output=True, text=True, env=env, timeout=180)
    if r.returncode != 0:  # the machine cannot host a Ray head node (shared memory, ports)
        pytest.skip(
            f"ray start failed on this machine: {r.stderr.strip().splitlines()[-1][:200] if r.stderr.strip() else r.returncode}"
        )
    try:
        st = run_sweep(
            SweepArgs(
                "fetch-smoke",
                ray_address=f"127.0.0.1:{port}",
                cpus_per_run=1,
                out=tmp_path / "r",
                progress=False,
            )
        )
        assert {k: v["state"] for k, v in st.items()} == {
            "full-s0": "done",
            "pss-top-k8-s0": "done",
        }
        for rid in st:
            assert _evals(tmp_path / "r" / rid / "evals.csv") == [0, 80, 160]
            assert (tmp_path / "r" / rid / "done.json").exists()
    finally:
        import ray

        ray.shutdown()
        subprocess.run([str(ray_bin), "stop", "--force"], capture_output=True, env=env, timeout=120)


def test_the_diagnosis_sweep_changes_one_factor_at_a_time_from_its_baseline():
    import dataclasses

    from pss.experiments.sweeps import CAN_DIAGNOSIS_ABLATIONS

    def flat(cfg) -> dict:
        d = dataclasses.asdict(cfg)
        sac = d.pop("sac")
        return {**d, **{f"sac.{k}": v for k, v in sac.items()}, "name": None}

    configs = {rid: cfg for rid, _, _, cfg in SWEEPS["can-flow-diagnosis"].configs()}
    base = flat(configs["baseline-s0"])
    assert base["eval_policy"] == "both" and base["seed"] == 0 and base["mode"] == "pss"
    assert base["task"] == "robomimic-can" and base["family"] == "flow"
    assert base["total_env_steps"] == 24_000 and base["warmup_steps"] == 300  # can-flow-cpu's
    assert base["updates_per_vector_step"] == 8.0 and base["sac.hidden"] == (256, 256, 256)
    assert len(configs) == len(CAN_DIAGNOSIS_ABLATIONS)
    for name, over, _ in CAN_DIAGNOSIS_ABLATIONS[1:]:
        d = flat(configs[f"{name}-s0"])
        changed = {k for k in d if d[k] != base[k]} - {"eval_policy"}
        named = {f"sac.{k}" for k in over.get("sac", {})} | (set(over) - {"sac"})
        assert changed == named, name  # exactly the factor, nothing else


@pytest.mark.parametrize(
    "name, twin, shared, arm, field, value",
    [
        # pixel SAC against the base's features: the features arm is fetch-visual-flow's PSS run
        ("fetch-visual-encoder", "fetch-visual-flow", "pss-top-k8", "pss-top-k8-pixels",
         "sac_image_encoder", "sac"),
        # the re-probed basis on Can: the global arm is can-confirm's PSS run
        ("can-adaptive", "can-confirm", "pss", "pss-reprobe", "adapt", "reprobe"),
    ],
)  # fmt: skip
def test_a_comparison_sweep_reuses_its_twin_and_changes_one_field(
    tmp_path, name, twin, shared, arm, field, value
):
    import dataclasses

    from pss.experiments.sweep import find_reusable
    from pss.utils.common import write_json

    sw, tw = sweep(name), sweep(twin)
    assert sw.seeds == tw.seeds and sw.final_window == tw.final_window
    ours = {rid: cfg for rid, _, _, cfg in sw.configs()}
    theirs = {rid: cfg for rid, _, _, cfg in tw.configs()}
    for seed in sw.seeds:
        a, b = ours[f"{shared}-s{seed}"], theirs[f"{shared}-s{seed}"]
        assert dataclasses.asdict(a) == dataclasses.asdict(b)  # one run, not a look-alike
        c = dataclasses.asdict(ours[f"{arm}-s{seed}"])
        changed = {k for k, v in c.items() if v != dataclasses.asdict(a)[k]}
        assert changed == {field} and c[field] == value
    # a finished twin run in a sibling folder is found (and the other arm's is not)
    defn = tw.definition(tw.seeds)
    seed = sw.seeds[0]
    rec = next(r for r in defn["runs"] if r["id"] == f"{shared}-s{seed}")
    write_json(tmp_path / twin / rec["id"] / "config.json", {"train": rec["train"]})
    write_json(tmp_path / twin / rec["id"] / "done.json", {"run": rec["id"]})
    mine = {r["id"]: r for r in sw.definition(sw.seeds)["runs"]}
    assert find_reusable(tmp_path / name, mine[f"{shared}-s{seed}"]) == tmp_path / twin / rec["id"]
    # a finished run under the shared id whose config is the other arm's is not reused for it
    other = tmp_path / "other" / f"{shared}-s{seed}"
    write_json(other / "config.json", {"train": mine[f"{arm}-s{seed}"]["train"]})
    write_json(other / "done.json", {"run": other.name})
    (tmp_path / twin / rec["id"] / "done.json").unlink()
    assert find_reusable(tmp_path / name, mine[f"{shared}-s{seed}"]) is None
    if field == "sac_image_encoder":  # the report reads each arm's label from its config
        import numpy as np

        from pss.experiments.report.runs import Run

        for r in mine.values():
            e = np.array([])
            assert Run(tmp_path, r["train"], e, e, 0, None, "", "").sac_sees == r["label"]
