"""``pss train`` and ``pss probe`` against a ``pss serve`` the test starts: no local checkpoint,
the widths, normalization and checkpoint hash come from the server (docs/remote-policies.md)."""

from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest

from pss.cli import main
from tests.serving import served_base

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")
pytest.importorskip("websockets", reason="needs the robot extra (websockets)")

TINY = [
    "--n-envs", "2", "--total-env-steps", "320", "--eval-every", "160", "--eval-episodes", "2",
    "--eval-n-envs", "2", "--warmup-steps", "10", "--updates-per-vector-step", "1",
    "--sac.hidden", "32", "32", "--sac.batch-size", "32", "--probe-n", "8",
    "--replay-capacity", "5000", "--log-every", "80", "--no-progress", "--device", "cpu",
]  # fmt: skip


@pytest.fixture(scope="module")
def served():
    """``(url, process)`` of ``pss serve --task fetch-pick-place --port 0`` in a subprocess."""
    with served_base("fetch-pick-place") as out:
        yield out


def _base():
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    return load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))


def _projector(path):
    from pss.steering.basis import SteeringBasis

    V = SteeringBasis.load(path).Vk.astype(np.float64)
    return V @ V.T


def test_pss_train_steers_a_served_base_with_no_local_checkpoint(served, tmp_path, capsys):
    url, _ = served
    out = tmp_path / "served"
    argv = ["train", "diffusion-fetch-pick-place-pss", "--server", url, "--run-dir", str(out)]
    from pss.remote.generator import RemoteGenerator

    watch = RemoteGenerator(url)  # the server's own count of decode requests
    before = watch.health()["served"]
    assert main(argv + TINY) == 0
    assert watch.health()["served"] > before  # every decode went to the server: none is local
    watch.close()
    rec = json.loads((out / "config.json").read_text())
    base = _base()
    assert rec["checkpoint"] is None and rec["train"]["server"] == url
    assert rec["checkpoint_hash"] == base.metadata["checkpoint_hash"]  # announced by the server
    assert rec["generator"]["server"] == url and rec["generator"]["noise_shape"] == [4, 4]
    rows = (out / "evals.csv").read_text().splitlines()
    assert len(rows) == 1 + 3  # header, evaluations at 0, 160, 320 env steps
    logs = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert max(x.get("train/updates", 0) for x in logs) > 0  # SAC learned from served chunks
    # the probe went through the server: the basis of a local run of the same config, to the
    # float32 rounding of decoding in requests of max_rows rows
    local = tmp_path / "local"
    probe = ["probe", "--task", "fetch-pick-place", "--out", str(local), "--n", "8"]
    assert main(probe + ["--n-envs", "2"]) == 0  # the run probes with min(n_envs, 4) workers
    np.testing.assert_allclose(
        _projector(out / "basis.npz"), _projector(local / "basis.npz"), atol=1e-3
    )
    # a resume at another address of the same base is allowed (where it is served is
    # operational); its hash still has to match
    from pss.remote.server import PolicyServer

    other = PolicyServer(base, "127.0.0.1", 0, task="fetch-pick-place").start()
    try:
        moved = ["--server", f"ws://127.0.0.1:{other.port}", "--total-env-steps", "480"]
        assert main(argv + TINY + moved) == 0  # the last value of an option counts
        assert other.served > 0
    finally:
        other.stop()
    assert len((out / "evals.csv").read_text().splitlines()) == 1 + 4
    # ... and a server of another base is refused on resume, changing nothing
    from pss.generators import load_generator
    from pss.generators.zoo import robot_base

    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    longer = PolicyServer(load_generator(robot_base("fetch-pick-place", "diffusion")), port=0)
    longer.start()
    try:
        moved = ["--server", f"ws://127.0.0.1:{longer.port}", "--total-env-steps", "640"]
        assert main(argv + TINY + moved) == 2
    finally:
        longer.stop()
    assert "checkpoint contents" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_pss_probe_takes_the_task_from_the_server(served, tmp_path):
    url, _ = served
    remote, local = tmp_path / "remote", tmp_path / "local"
    assert main(["probe", "--server", url, "--out", str(remote), "--n", "8", "--json"]) == 0
    assert main(["probe", "--task", "fetch-pick-place", "--out", str(local), "--n", "8"]) == 0
    a = json.loads((remote / "spectrum.json").read_text())
    b = json.loads((local / "spectrum.json").read_text())
    assert a["task"] == "fetch-pick-place" and a["family"] == "diffusion"
    assert a["checkpoint_hash"] == b["checkpoint_hash"] == _base().metadata["checkpoint_hash"]
    np.testing.assert_allclose(a["energy"], b["energy"], atol=1e-4)


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["diffusion-fetch-pick-place-pss", "--family", "flow"],
            r"serves a diffusion base; the run asks for family 'flow' \(pass --family diffusion\)",
        ),
        (["diffusion-lift-pss"], r"serves a base for 'fetch-pick-place', not 'robomimic-lift'"),
    ],
)
def test_a_served_base_that_does_not_fit_the_run_is_refused_in_one_line(
    served, tmp_path, capsys, argv, message
):
    url, _ = served
    out = tmp_path / "refused"
    rc = main(["train", *argv, "--server", url, "--run-dir", str(out)] + TINY)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and re.search(message, err) and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_a_dead_server_is_one_line_and_writes_nothing(tmp_path, capsys):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "dead"
    url = f"ws://127.0.0.1:{port}"
    t0 = time.time()
    rc = main(["probe", "--server", url, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert time.time() - t0 < 30  # the connect deadline (10 s), not a hang
    assert rc == 2 and f"no policy server at {url}" in err and len(err.splitlines()) == 1, err
    assert not out.exists()
