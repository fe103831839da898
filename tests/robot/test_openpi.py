"""openpi's wire, with real peers: openpi-client's WebsocketClientPolicy against `pss serve`, and
PSS steering a policy behind a server that behaves as openpi's own (pss.remote.openpi_style:
it closes the connection after an error) -- the same chunks as decoding locally, for the same
noise, sent shaped [H, A] as the policy takes it."""

import numpy as np
import pytest
import torch

openpi_client = pytest.importorskip("openpi_client", reason="needs the dev extra (openpi-client)")
from openpi_client import websocket_client_policy  # noqa: E402

pytest.importorskip("websockets", reason="needs the robot extra (websockets)")


@pytest.fixture(scope="module")
def base():
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    return load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))


@pytest.fixture(scope="module")
def pss_server(base):
    from pss.remote.server import PolicyServer

    srv = PolicyServer(base, "127.0.0.1", 0).start()
    yield srv
    srv.stop()


def test_openpis_client_gets_actions_from_pss_serve(pss_server, base):
    policy = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=pss_server.port)
    meta = policy.get_server_metadata()
    assert meta["state_key"] == "state" and (meta["horizon"], meta["action_dim"]) == (4, 4)
    rng = np.random.default_rng(0)
    state = rng.uniform(-1, 1, 28).astype(np.float32)
    prior = policy.infer({"state": state})  # no noise: the server draws from the prior
    assert prior["actions"].shape == (4, 4) and np.isfinite(prior["actions"]).all()
    again = policy.infer({"state": state})["actions"]
    assert not np.array_equal(again, prior["actions"])  # fresh prior noise every time
    assert prior["server_timing"]["infer_ms"] > 0
    w = rng.normal(size=(4, 4)).astype(np.float32)
    a1 = policy.infer({"state": state, "noise": w})["actions"]
    a2 = policy.infer({"state": state, "noise": w})["actions"]
    np.testing.assert_array_equal(a1, a2)  # the same noise, the same chunk
    local = base.decode(torch.from_numpy(state[None]), torch.from_numpy(w.reshape(1, 16)))[0]
    np.testing.assert_allclose(a1, local.numpy(), atol=1e-6, rtol=0)
    flat = policy.infer({"state": state, "noise": w.reshape(16)})["actions"]  # noise as [D]
    np.testing.assert_array_equal(flat, a1)
    with pytest.raises(RuntimeError, match="no 'state'"):  # openpi's way of reporting an error
        policy.infer({"image": np.zeros((8, 8, 3), np.uint8)})
    assert policy.infer({"state": state, "noise": w})["actions"].shape == (4, 4)  # still open


class PolicyWithNoise:
    """Stands in for an openpi ``Policy``: ``infer(obs, *, noise=None)`` (openpi's documented
    signature) around a PSS base. Like pi0, it takes its noise shaped as the chunk, [H, A], and
    nothing else (a flat [D] is an error, as a reshape would hide a client that sends it flat)."""

    def __init__(self, gen) -> None:
        self.gen = gen
        self.rng = torch.Generator().manual_seed(0)
        self.calls = 0

    def infer(self, obs, *, noise=None):
        self.calls += 1
        s = torch.as_tensor(np.array(obs["state"], np.float32))[None]
        if noise is None:
            w = torch.randn(1, self.gen.noise_dim, generator=self.rng)
        else:
            shape = (self.gen.horizon, self.gen.action_dim)
            if np.shape(noise) != shape:
                raise ValueError(f"noise must be {list(shape)}, got {list(np.shape(noise))}")
            w = torch.as_tensor(np.array(noise, np.float32)).reshape(1, -1)
        return {"actions": self.gen.decode(s, w)[0].numpy()}


@pytest.fixture(scope="module")
def openpi_server(base):
    """openpi's server as it behaves (pss.remote.openpi_style): metadata first, DSRL's noise
    patch, a traceback as a text frame on error and then the connection closed."""
    from pss.remote.openpi_style import OpenpiStyleServer, with_noise_from_request

    inner = PolicyWithNoise(base)
    srv = OpenpiStyleServer(with_noise_from_request(inner), {"policy": "pss base"}).start()
    srv.inner = inner
    yield srv
    srv.stop()


def _expect(base):
    return {"obs_dim": 28, "noise_dim": 16, "horizon": 4, "action_dim": 4}


def test_steering_through_an_openpi_server_equals_local_decoding(openpi_server, base):
    from pss.remote.generator import RemoteGenerator

    r = RemoteGenerator(f"ws://127.0.0.1:{openpi_server.port}", expect=_expect(base))
    assert not r.client.batched  # a stock openpi server: one observation per request
    obs = torch.randn(3, 28, generator=torch.Generator().manual_seed(2)).clamp(-1, 1)
    w = torch.randn(3, 16, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(r.decode(obs, w), base.decode(obs, w), atol=1e-6, rtol=0)
    assert r.last_timing["infer_ms"] > 0
    from pss.errors import PSSError
    from pss.remote.faults import PolicyDied

    with pytest.raises(PSSError, match="policy server at .*: KeyError") as e:
        r.client._actions({"not": "an observation"}, False)  # its traceback, as one line
    assert "\n" not in str(e.value)
    with pytest.raises(PolicyDied, match="closed the connection"):  # as openpi's server does
        r.decode(obs, w)
    r.close()
    again = RemoteGenerator(f"ws://127.0.0.1:{openpi_server.port}", expect=_expect(base))
    torch.testing.assert_close(again.decode(obs, w), base.decode(obs, w), atol=1e-6, rtol=0)
    again.close()


def test_a_robot_session_through_an_openpi_server_equals_the_local_session(
    openpi_server, tiny_fetch_session, tmp_path
):
    from pss.remote.generator import RemoteGenerator

    calls = {}

    def session(name, **kw):
        s = tiny_fetch_session(tmp_path / name, **kw)  # a served base is probed through it
        calls[name] = openpi_server.inner.calls
        s.run()
        rb = s.learner.replay
        rows = torch.cat(
            [rb.obs["state"][: len(rb)], rb.action[: len(rb)], rb.reward[: len(rb), None]], 1
        )
        return s, rows

    from pss.errors import PSSError
    from pss.generators.zoo import builtin_checkpoint

    _, local = session("local")
    url = f"ws://127.0.0.1:{openpi_server.port}"
    # a stock openpi server announces none of the base's widths: a local copy must say them
    with pytest.raises(PSSError, match=r"does not announce \['obs_dim', 'noise_dim'"):
        tiny_fetch_session(tmp_path / "no-copy", server=url)
    assert not (tmp_path / "no-copy").exists()  # refused before the folder was made
    before = openpi_server.inner.calls
    ck = builtin_checkpoint("fetch-pick-place", "diffusion")
    s, remote = session("remote", server=url, checkpoint=ck)
    assert isinstance(s.policy.gen, RemoteGenerator)
    assert calls["remote"] > before  # the probe's decodes went to the server
    assert openpi_server.inner.calls - calls["remote"] == len(remote)  # and every query
    # the probe's rows went one per request, not in one batch: the same basis up to float32
    # rounding (compared as projectors, which do not see an eigenvector's sign) ...
    from pss.steering.basis import SteeringBasis

    P = [
        (lambda V: V @ V.T)(SteeringBasis.load(tmp_path / n / "basis.npz").Vk.astype(np.float64))
        for n in ("local", "remote")
    ]
    np.testing.assert_allclose(P[1], P[0], atol=1e-3, rtol=0)  # another basis: ~0.1
    # ... so the same blocks, to that rounding
    torch.testing.assert_close(remote, local, atol=1e-3, rtol=0)
