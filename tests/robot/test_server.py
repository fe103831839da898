"""`pss serve` on the loopback address: handshake, decode equal to the local one, health, one
clear error for a mismatch, a timeout and a dead server, an error reply (and the connection kept)
for any frame that is not a valid request, a row cap that keeps a large request from starving a
small one; the wire never unpickles."""

import pickle
import time
import urllib.request

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.remote.faults import InferenceTimeout, PolicyDied
from pss.remote.wire import WireError, pack, unpack

pytest.importorskip("websockets", reason="needs the robot extra (websockets)")


@pytest.fixture()
def base():
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    return load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))


@pytest.fixture()
def server(base):
    from pss.remote.server import PolicyServer

    srv = PolicyServer(base, "127.0.0.1", 0).start()
    yield srv
    srv.stop()


def test_remote_decode_equals_local_and_the_handshake_carries_metadata(server, base):
    from pss.remote.generator import RemoteGenerator
    from pss.remote.server import normalization_hash

    r = RemoteGenerator(
        f"ws://127.0.0.1:{server.port}",
        expect={
            "obs_dim": 28,
            "noise_dim": 16,
            "normalization_hash": normalization_hash(base.normalization),
        },
    )
    assert (r.obs_dim, r.noise_dim, r.horizon, r.action_dim) == (28, 16, 4, 4)
    assert r.meta["nfe"] == 8 and r.meta["family"] == "diffusion"
    assert r.meta["checkpoint_hash"] == base.metadata["checkpoint_hash"]
    obs = torch.randn(3, 28, generator=torch.Generator().manual_seed(0))
    w = torch.randn(3, 16, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(r.decode(obs, w), base.decode(obs, w), atol=1e-6, rtol=0)
    assert r.last_timing["infer_ms"] > 0
    h = r.health()
    assert h["ok"] and h["served"] == 1
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=5) as resp:
        assert resp.status == 200 and resp.read() == b"ok\n"
    # the caller supplies the noise: the steering stays on this side of the wire
    assert not torch.equal(r.decode(obs, w), r.decode(obs, -w))
    r.close()


def test_a_mismatch_a_bad_request_a_timeout_and_a_dead_server_each_give_one_error(server, base):
    from pss.remote.generator import RemoteGenerator
    from pss.remote.server import PolicyServer

    url = f"ws://127.0.0.1:{server.port}"
    for _ in range(3):  # each refused handshake closes the connection it opened
        with pytest.raises(PSSError, match="does not match: obs_dim expected 19, server has 28"):
            RemoteGenerator(url, expect={"obs_dim": 19})
    deadline = time.time() + 5
    while server.connections and time.time() < deadline:
        time.sleep(0.02)
    assert server.connections == 0
    r = RemoteGenerator(url)
    with pytest.raises(PSSError, match=r"noise"):
        r.decode(torch.zeros(1, 28), torch.zeros(1, 5))  # refused by the client's own check
    assert r.decode(torch.zeros(1, 28), torch.zeros(1, 16)).shape == (1, 4, 4)

    class Slow:
        obs_dim, noise_dim, horizon, action_dim, nfe, family = 28, 16, 4, 4, 8, "slow"
        metadata, normalization, noise_shape = {}, None, (4, 4)
        device = torch.device("cpu")

        def decode(self, obs, noise):  # a chunk that says which state it answers
            time.sleep(0.05 if obs.shape[0] == 1 and float(obs.abs().sum()) == 0 else 1.5)
            return obs[:, :1, None].expand(-1, 4, 4).clone()

    slow = PolicyServer(Slow(), "127.0.0.1", 0).start()
    try:
        rs = RemoteGenerator(f"ws://127.0.0.1:{slow.port}", timeout_s=0.3)
        with pytest.raises(InferenceTimeout, match="did not answer within 0.30 s"):
            rs.decode(torch.full((1, 28), 0.25), torch.zeros(1, 16))
        # the late answer (for 0.25) is still on its way: it is dropped, never returned as the
        # answer to the next request, and the connection stays usable
        rs.client.timeout_s = 5.0
        got = rs.decode(torch.full((1, 28), 0.75), torch.zeros(1, 16))
        assert torch.all(got == 0.75), got
        assert torch.all(rs.decode(torch.zeros(1, 28), torch.zeros(1, 16)) == 0.0)
        rs.close()
    finally:
        slow.stop()
    server.stop()
    with pytest.raises(PolicyDied, match="closed the connection"):
        r.decode(torch.zeros(1, 28), torch.zeros(1, 16))
    t0 = time.time()
    with pytest.raises(PolicyDied, match="no policy server at"):
        RemoteGenerator(url, connect_timeout_s=1.0)
    assert time.time() - t0 < 10


@pytest.mark.parametrize("dtype", ["|O", "<c16", "<U3", "|V4", "<M8[s]", "|S2"])
def test_the_wire_refuses_non_numeric_dtypes_both_ways(dtype):
    with pytest.raises(WireError, match="cannot be sent"):
        pack({"x": np.zeros(2, dtype=np.dtype(dtype))})
    for kind in (b"__ndarray__", b"__npgeneric__"):
        forged = {kind: True, b"dtype": dtype, b"shape": [1], b"data": pickle.dumps([1])}
        with pytest.raises(WireError, match="refused"):
            unpack(pack({"x": forged}))


def test_the_wire_tags_arrays_refuses_objects_and_never_unpickles():
    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    back = unpack(pack({"x": a, "n": np.int64(3)}))
    np.testing.assert_array_equal(back["x"], a)
    assert back["x"].dtype == np.float32 and not back["x"].flags.writeable  # read-only view
    assert back["n"] == 3 and type(back["n"]) is np.int64
    with pytest.raises(WireError, match="dtype object cannot be sent"):
        pack({"x": np.array([object()])})
    for keys in (
        (b"__ndarray__", b"dtype", b"shape", b"data"),
        ("__ndarray__", "dtype", "shape", "data"),
    ):
        forged = pack({"x": dict(zip(keys, (True, "|O", [1], pickle.dumps([1])), strict=True))})
        with pytest.raises(WireError, match="arrays of dtype object refused"):
            unpack(forged)
    with pytest.raises(WireError, match="malformed message"):
        unpack(pickle.dumps({"a": 1}))  # a pickle is not a message
    with pytest.raises(WireError, match="exceeds"):
        unpack(b"\x00" * 100, max_bytes=10)


def test_a_training_session_can_decode_through_the_server(
    server, base, tiny_fetch_session, tmp_path
):
    """No local base: the session's widths, normalization and hash come from the server, which
    is probed and decodes every block."""
    import json

    from pss.remote.generator import RemoteGenerator

    probed = server.served
    s = tiny_fetch_session(tmp_path / "remote", server=f"ws://127.0.0.1:{server.port}")
    assert server.served > probed  # the basis was probed through the server
    assert isinstance(s.policy.gen, RemoteGenerator)
    assert s.policy.gen.normalization.digest() == base.normalization.digest()
    rec = json.loads((tmp_path / "remote" / "config.json").read_text())
    assert rec["checkpoint"] is None
    assert rec["checkpoint_hash"] == base.metadata["checkpoint_hash"]
    assert rec["train"]["server"] == f"ws://127.0.0.1:{server.port}"
    before = server.served
    res = s.run()
    assert res["episodes"] == 2 and server.served - before == len(s.learner.replay)
    s.policy.gen.close()


def _raw(url):
    from websockets.sync.client import connect

    ws = connect(url, compression=None, ping_interval=None)
    meta = unpack(ws.recv(timeout=5))
    return ws, meta


def test_any_frame_that_is_not_a_request_gets_an_error_and_the_connection_stays(server):
    import msgpack

    ws, meta = _raw(f"ws://127.0.0.1:{server.port}")
    assert meta["state_key"] == "state" and meta["protocol"] == "openpi"
    for frame in (
        msgpack.packb(7),
        msgpack.packb([1, 2]),
        b"\xc1garbage",
        pack({"no": "state"}),
        "text",
    ):
        ws.send(frame)
        reply = ws.recv(timeout=5)
        assert isinstance(reply, str) and reply.startswith("pss serve: "), reply  # an error frame
    ws.send(pack({"state": np.zeros(28, np.float32), "noise": np.zeros((4, 4), np.float32)}))
    ok = unpack(ws.recv(timeout=5))  # the next request on the same connection is answered
    assert ok["actions"].shape == (4, 4) and np.isfinite(ok["actions"]).all()
    ws.close()


def test_a_large_request_is_refused_before_the_decode_lock(base):
    """While a slow decode holds the lock, a request over the row cap is refused at once."""
    import threading

    from pss.remote.server import PolicyServer

    gate = threading.Event()

    class Gated:
        obs_dim, noise_dim, horizon, action_dim, nfe, family = 28, 16, 4, 4, 8, "gated"
        metadata, normalization, noise_shape = {}, None, (4, 4)
        device = torch.device("cpu")
        warm = True

        def decode(self, obs, noise):
            if not self.warm:
                gate.wait(10)
            self.warm = False
            return torch.zeros(obs.shape[0], 4, 4)

    srv = PolicyServer(Gated(), "127.0.0.1", 0, max_rows=8).start()
    try:
        url = f"ws://127.0.0.1:{srv.port}"
        slow, _ = _raw(url)
        slow.send(pack({"state": np.zeros(28, np.float32)}))  # holds the lock until the gate opens
        time.sleep(0.2)
        big, _ = _raw(url)
        big.send(pack({"state": np.zeros((9, 28), np.float32)}))
        err = big.recv(timeout=2)  # answered while the gate is still closed
        assert isinstance(err, str) and "9 rows" in err and not gate.is_set()
        gate.set()
        assert unpack(slow.recv(timeout=5))["actions"].shape == (4, 4)
        slow.close()
        big.close()
    finally:
        gate.set()
        srv.stop()


def test_a_long_chunk_base_is_served_with_its_own_shape():
    from pss.generators import load_generator
    from pss.generators.zoo import robot_base
    from pss.remote.server import PolicyServer

    gen = load_generator(robot_base("fetch-pick-place", "diffusion"))
    srv = PolicyServer(gen, "127.0.0.1", 0).start()
    try:
        ws, meta = _raw(f"ws://127.0.0.1:{srv.port}")
        assert (meta["horizon"], meta["action_dim"], meta["noise_dim"]) == (8, 4, 32)
        w = np.random.default_rng(0).normal(size=(8, 4)).astype(np.float32)
        ws.send(pack({"state": np.zeros(28, np.float32), "noise": w}))
        got = unpack(ws.recv(timeout=5))["actions"]
        local = gen.decode(torch.zeros(1, 28), torch.from_numpy(w.reshape(1, 32)))[0].numpy()
        assert got.shape == (8, 4)
        np.testing.assert_allclose(got, local, atol=1e-6, rtol=0)  # [H, A] read as H rows of A
        ws.close()
    finally:
        srv.stop()


def test_a_large_request_is_refused_and_cannot_starve_a_small_one(base):
    import threading

    from pss.remote.generator import RemoteGenerator
    from pss.remote.server import PolicyServer

    srv = PolicyServer(base, "127.0.0.1", 0, max_rows=64).start()
    try:
        url = f"ws://127.0.0.1:{srv.port}"
        big, _ = _raw(url)
        big.send(pack({"state": np.zeros((70_000, 28), np.float32)}))
        small = RemoteGenerator(url, timeout_s=2.0)
        t0 = time.perf_counter()
        done = threading.Event()

        def ask():
            small.decode(torch.zeros(1, 28), torch.zeros(1, 16))
            done.set()

        th = threading.Thread(target=ask)
        th.start()
        th.join(5)
        assert done.is_set() and time.perf_counter() - t0 < 2.0  # answered within its timeout
        err = big.recv(timeout=5)
        assert isinstance(err, str) and "70000 rows" in err and "--max-rows" in err
        big.close()
        small.close()
    finally:
        srv.stop()


def test_empty_wrong_width_and_non_finite_states_get_an_error_frame_not_an_internal_one(server):
    ws, _ = _raw(f"ws://127.0.0.1:{server.port}")
    for state in (
        np.zeros(0, np.float32),
        np.zeros((0, 28), np.float32),
        np.zeros(27, np.float32),
        np.full(28, np.nan, np.float32),
    ):
        ws.send(pack({"state": state}))
        reply = ws.recv(timeout=5)
        assert isinstance(reply, str) and reply.startswith("pss serve: "), reply
        assert "internal error" not in reply and "'state' must be finite numbers" in reply, reply
    noise = np.zeros(16, np.float32)
    noise[3] = np.inf  # NaN or inf noise would come back as NaN actions to a robot
    ws.send(pack({"state": np.zeros(28, np.float32), "noise": noise}))
    reply = ws.recv(timeout=5)
    assert isinstance(reply, str) and "'noise' must be finite numbers" in reply, reply
    ws.close()


def test_the_error_for_a_map_without_state_names_a_bounded_number_of_keys(server):
    from pss.remote.server import ECHO_CHARS, ECHO_KEYS

    ws, _ = _raw(f"ws://127.0.0.1:{server.port}")
    huge = {("k" * 1000) + str(i): i for i in range(5_000)}  # 5 MB of key text if echoed
    ws.send(pack(huge))
    reply = ws.recv(timeout=10)
    assert reply.startswith("pss serve: ") and "no 'state'" in reply
    assert len(reply) < 300 + ECHO_KEYS * (ECHO_CHARS + 4)  # a line, not the request back
    assert f"and {5_000 - ECHO_KEYS} more" in reply
    ws.close()


def test_connections_past_the_cap_are_refused_with_one_line_and_the_others_kept(base):
    from pss.remote.server import PolicyServer

    srv = PolicyServer(base, "127.0.0.1", 0, max_connections=2).start()
    try:
        url = f"ws://127.0.0.1:{srv.port}"
        a, _ = _raw(url)
        b, _ = _raw(url)
        from websockets.sync.client import connect

        c = connect(url, ping_interval=None, compression=None, proxy=None)
        first = c.recv(timeout=5)
        assert isinstance(first, str) and "refused" in first and "--max-connections" in first
        c.close()
        a.send(pack({"state": np.zeros(28, np.float32)}))  # the admitted ones are still served
        assert unpack(a.recv(timeout=5))["actions"].shape == (4, 4)
        a.close()
        deadline = time.time() + 5
        while srv.connections > 1 and time.time() < deadline:
            time.sleep(0.05)
        d, meta = _raw(url)  # a slot freed: a new client is admitted again
        assert meta["protocol"] == "openpi"
        d.close()
        b.close()
    finally:
        srv.stop()


def test_a_served_session_deploys_through_its_recorded_server_and_refuses_another_base(
    server, tiny_fetch_session, tmp_path, capsys
):
    from pss.cli import main
    from pss.generators import load_generator
    from pss.generators.zoo import robot_base
    from pss.remote.server import PolicyServer

    url = f"ws://127.0.0.1:{server.port}"
    s = tiny_fetch_session(tmp_path / "remote", server=url)
    s.run()
    s.policy.gen.close()
    capsys.readouterr()
    before = server.served
    cli = ["robot", "deploy", str(tmp_path / "remote"), "--sim", "fetch-pick-place",
           "--virtual-clock", "--episodes", "1", "--max-waypoints", "12", "--no-progress"]  # fmt: skip
    assert main(cli + ["--out", str(tmp_path / "d")]) == 0
    err = capsys.readouterr().err
    assert f"trained against the base served at {url}" in err  # said, never a surprise
    assert server.served > before and (tmp_path / "d" / "deploy.json").exists()
    # a server of another base is refused in one line before anything is written
    other = PolicyServer(load_generator(robot_base("fetch-pick-place", "diffusion")), port=0)
    other.start()
    try:
        moved = ["--out", str(tmp_path / "d2"), "--server", f"ws://127.0.0.1:{other.port}"]
        assert main(cli + moved) == 2
    finally:
        other.stop()
    err = capsys.readouterr().err.strip()
    assert "was trained on the base with checkpoint hash" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "d2").exists()


def test_many_noises_for_one_state_are_one_request_and_the_shape_is_announced(server, base):
    """A probe's rows of one state travel in one request (``noise [N, H, A]`` beside an unbatched
    state), bounded by ``noise_batch``; the metadata announces the noise shape and chunk."""
    ws, meta = _raw(f"ws://127.0.0.1:{server.port}")
    assert meta["noise_shape"] == [4, 4] and meta["action_horizon"] == 4
    assert meta["noise_batch"] == server.max_rows
    state = torch.rand(28, generator=torch.Generator().manual_seed(3)) * 2 - 1
    w = torch.randn(5, 16, generator=torch.Generator().manual_seed(4))
    served = server.served
    ws.send(pack({"state": state.numpy(), "noise": w.numpy().reshape(5, 4, 4)}))
    out = unpack(ws.recv(timeout=10))["actions"]
    assert out.shape == (5, 4, 4) and server.served == served + 1
    local = base.decode(state.expand(5, 28), w)
    np.testing.assert_allclose(out, local.numpy(), atol=1e-6, rtol=0)
    ws.send(pack({"state": state.numpy(), "noise": w.numpy()}))  # flat [N, D] too
    np.testing.assert_allclose(unpack(ws.recv(timeout=10))["actions"], out, atol=0, rtol=0)
    ws.send(pack({"state": state.numpy(), "noise": w[:1].numpy().reshape(1, 4, 4)}))  # N = 1
    np.testing.assert_allclose(unpack(ws.recv(timeout=10))["actions"], out[:1], atol=1e-5, rtol=0)
    ws.send(pack({"state": state.numpy(), "noise": w[0].numpy().reshape(4, 4)}))  # no batch axis
    assert unpack(ws.recv(timeout=10))["actions"].shape == (4, 4)
    too_many = np.zeros((server.max_rows + 1, 4, 4), np.float32)
    ws.send(pack({"state": state.numpy(), "noise": too_many}))
    reply = ws.recv(timeout=10)
    assert isinstance(reply, str) and f"request has {server.max_rows + 1} noises" in reply
    ws.send(
        pack({"state": np.stack([state.numpy()] * 2), "noise": w.numpy()})
    )  # 2 states, 5 noises
    reply = ws.recv(timeout=10)
    assert (
        isinstance(reply, str) and "'noise' must be finite numbers of shape [4, 4] or [16]" in reply
    )
    ws.close()
