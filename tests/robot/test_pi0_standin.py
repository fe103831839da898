"""PSS against a pi0-layout policy behind a server that behaves as openpi's own
(pss.remote.openpi_style): openpi's keys and shapes checked, noise and actions [50, 32], metadata
{}, the connection closed after an error. Probe -> train -> deploy runs against it through the
shipped observation map on the simulated camera robot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pss.errors import PSSError

openpi_client = pytest.importorskip("openpi_client", reason="needs the dev extra (openpi-client)")
pytest.importorskip("websockets", reason="needs the robot extra (websockets)")
from openpi_client import image_tools, websocket_client_policy  # noqa: E402

VISUAL_FLOW = (
    Path(__file__).resolve().parents[2] / "src/pss/assets/bases/fetch-pick-place_flow_visual.pt"
)
CAMERA = "image.external_camera_0"


@pytest.fixture(scope="module")
def base():
    from pss.generators import load_generator

    return load_generator(VISUAL_FLOW)


@pytest.fixture
def standin(base):
    from pss.remote.openpi_style import OpenpiStyleServer, Pi0LayoutPolicy, with_noise_from_request

    policy = Pi0LayoutPolicy(base)
    srv = OpenpiStyleServer(with_noise_from_request(policy)).start()
    srv.policy = policy
    yield srv
    srv.stop()


def _raw_states(base, rng, n):
    """Raw Fetch states inside the base's training range (the policy normalizes them)."""
    return base.normalization.unnormalize_obs(rng.uniform(-0.5, 0.5, (n, 28))).astype(np.float32)


def _libero_obs(base, rng):
    return {
        "observation/image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/wrist_image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/state": _raw_states(base, rng, 1)[0],
        "prompt": "pick up the block",
    }


def test_the_standin_answers_as_openpis_server_and_closes_after_an_error(standin, base):
    rng = np.random.default_rng(0)
    client = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=standin.port)
    assert client.get_server_metadata() == {}  # a stock openpi server announces nothing of pi0
    obs = _libero_obs(base, rng)
    out = client.infer(obs)  # no noise: pi0's prior
    assert out["actions"].shape == (50, 32) and out["server_timing"]["infer_ms"] > 0
    w = rng.normal(size=(50, 32)).astype(np.float32)
    a1, a2 = (client.infer({**obs, "noise": w})["actions"] for _ in range(2))
    np.testing.assert_array_equal(a1, a2)  # DSRL's patch: the request's noise decides the chunk
    assert not np.array_equal(a1, client.infer({**obs, "noise": -w})["actions"])
    assert (a1[:, 4:] == 0).all()  # pi0 pads the robot's 4 action columns to 32
    np.testing.assert_array_equal(a1[4:, :4], np.broadcast_to(a1[3, :4], (46, 4)))  # held
    batch = client.infer({**obs, "noise": np.stack([w, -w])})["actions"]  # N noises, one obs
    np.testing.assert_allclose(batch[0], a1, atol=1e-6, rtol=0)
    # openpi's input transforms refuse a wrong shape; so does the stand-in (each closes the
    # connection, so each gets a fresh client)
    for bad, message in (
        (
            {**obs, "observation/image": np.zeros((256, 256, 3), np.uint8)},
            r"must be uint8 \[224, 224, 3\]",
        ),
        ({**obs, "observation/state": obs["observation/state"][:27]}, r"must be 28 floats"),
        ({**obs, "noise": w[:, :7]}, r"'noise' must be finite \[50, 32\] or \[N, 50, 32\]"),
    ):
        c = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=standin.port)
        with pytest.raises(RuntimeError, match=message):
            c.infer(bad)
    with pytest.raises(RuntimeError, match=r"KeyError: .*'observation/wrist_image' missing"):
        client.infer({k: v for k, v in obs.items() if k != "observation/wrist_image"})
    assert "Traceback" in standin.errors[-1]
    from websockets.exceptions import ConnectionClosed

    with pytest.raises(ConnectionClosed):  # closed after its error, as openpi's server does
        client.infer(obs)


def test_pss_through_the_map_decodes_what_the_policy_decodes_in_batches_of_noises(standin, base):
    from pss.remote.faults import PolicyDied
    from pss.remote.generator import connect_base

    gen, task = connect_base(standin.url, "fetch-pick-place", obs_map="fetch-pi0-libero")
    assert task == "fetch-pick-place"
    assert (gen.noise_dim, gen.noise_shape, gen.horizon, gen.action_dim) == (1600, (50, 32), 4, 4)
    assert list(gen.observation_spec) == ["state", CAMERA]
    rng = np.random.default_rng(1)
    states = _raw_states(base, rng, 2)
    frames = rng.integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    obs = {"state": np.repeat(states, 3, 0), CAMERA: np.repeat(frames, 3, 0)}  # a probe's rows
    w = torch.randn(6, 1600, generator=torch.Generator().manual_seed(0))
    calls = standin.policy.calls
    chunk = gen.decode(obs, w)
    assert standin.policy.calls - calls == 2  # one request per observation, its 3 noises in it
    assert chunk.shape == (6, 4, 4)
    # the same as the base itself on what the server sees: raw state (normalized by the
    # policy), the frame resized to 224 by the map and back to 64 by the policy, noise[:4, :4]
    from pss.remote.obs_map import resize_image

    norm = base.normalization
    for i in range(6):
        seen = resize_image(
            image_tools.resize_with_pad(obs[CAMERA][i], 224, 224), (64, 64), "stretch"
        )
        x = norm.normalize_obs(obs["state"][i].astype(np.float64))[None].astype(np.float32)
        z = w[i].reshape(50, 32)[:4, :4].reshape(1, 16)
        with torch.no_grad():
            want = base.decode({"state": x, CAMERA: seen[None]}, z)[0].numpy()
        np.testing.assert_allclose(
            chunk[i].numpy(), norm.unnormalize_action(want), atol=1e-5, rtol=0
        )
    # one state, two frames: two observations, two requests; a cap of 2 noises per request
    frames2 = obs[CAMERA].copy()
    frames2[1] = 255 - frames2[1]
    calls = standin.policy.calls
    gen.decode({"state": np.repeat(states[:1], 6, 0), CAMERA: frames2[[0, 1, 1, 1, 1, 1]]}, w)
    assert standin.policy.calls - calls == 2
    import dataclasses

    from pss.remote.generator import RemoteGenerator

    for cap, requests in ((2, 4), (1, 6)):  # 3 + 3 rows: ceil(3 / cap) requests each
        g = RemoteGenerator(standin.url, obs_map=dataclasses.replace(gen.obs_map, noise_batch=cap))
        calls = standin.policy.calls
        torch.testing.assert_close(g.decode(obs, w), chunk, atol=1e-6, rtol=0)
        assert standin.policy.calls - calls == requests
        g.close()
    # noise the base does not read moves nothing: only 16 of the 1600 coordinates respond
    w2 = w.clone().reshape(6, 50, 32)
    w2[:, 4:, :] += 1.0
    w2[:, :, 4:] -= 1.0
    torch.testing.assert_close(gen.decode(obs, w2.reshape(6, 1600)), chunk, atol=1e-6, rtol=0)
    # a bad request: the server's traceback as one line, then the connection is gone
    with pytest.raises(
        PSSError, match=r"policy server at .*TypeError: 'prompt' must be a string"
    ) as e:
        gen.client.call(
            {**gen.obs_map.request({k: v[0] for k, v in obs.items()}, None), "prompt": 7}
        )
    assert "\n" not in str(e.value)
    with pytest.raises(PolicyDied, match="closed the connection"):
        gen.decode(obs, w)
    gen.close()


def test_the_noise_shape_and_the_widths_are_checked_at_connect(standin, tmp_path):
    from pss.remote.generator import connect_base
    from pss.remote.obs_map import SHIPPED

    raw = json.loads((SHIPPED / "fetch-pi0-libero.json").read_text())
    del raw["noise"]["shape"]
    p = tmp_path / "no-shape.json"
    p.write_text(json.dumps(raw))
    with pytest.raises(
        PSSError,
        match=r"neither the server's metadata nor the map gives the noise shape; add \"noise\": \{\"shape\": \[H, W\]\}",
    ) as e:
        connect_base(standin.url, "fetch-pick-place", obs_map=p)
    assert "\n" not in str(e.value)
    raw["noise"]["shape"] = [50, 32]
    raw["request"]["observation/state"]["shape"] = [25]
    p.write_text(json.dumps(raw))
    with pytest.raises(
        PSSError, match=r"obs/action dims 25/4, but task 'fetch-pick-place' needs 28/4"
    ):
        connect_base(standin.url, "fetch-pick-place", obs_map=p)


def test_a_pss_server_through_a_map_decodes_its_base_and_its_statistics_are_checked(tmp_path):
    """A map for ``pss serve`` (``normalized: true``): one row, and a probe's three rows of one
    state in one request, equal the local decode; a map that would send raw values to a server
    that announces statistics is refused."""
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint
    from pss.remote.generator import connect_base
    from pss.remote.server import PolicyServer

    local = load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))
    srv = PolicyServer(local, port=0).start()
    raw = {
        "request": {"state": {"from": "state", "shape": [28]}},
        "noise": {"shape": [4, 4], "batch": 8},
        "actions": {"horizon": 4, "use": [0, 4]},
        "normalized": True,
    }
    p = tmp_path / "pss.json"
    p.write_text(json.dumps(raw))
    url = f"ws://127.0.0.1:{srv.port}"
    try:
        gen, _ = connect_base(url, "fetch-pick-place", obs_map=p)
        assert gen.normalization.digest() == local.normalization.digest()
        s = torch.rand(1, 28, generator=torch.Generator().manual_seed(5)) * 2 - 1
        w = torch.randn(3, 16, generator=torch.Generator().manual_seed(6))
        served = srv.served
        torch.testing.assert_close(gen.decode(s, w[:1]), local.decode(s, w[:1]), atol=1e-6, rtol=0)
        torch.testing.assert_close(
            gen.decode(s.expand(3, 28), w), local.decode(s.expand(3, 28), w), atol=1e-6, rtol=0
        )
        assert srv.served - served == 2
        gen.close()
        raw["normalized"] = False
        p.write_text(json.dumps(raw))
        with pytest.raises(
            PSSError, match=r"announces normalization statistics .* set \"normalized\": true"
        ):
            connect_base(url, "fetch-pick-place", obs_map=p)
        raw["normalized"], raw["actions"]["horizon"] = True, 8
        p.write_text(json.dumps(raw))
        with pytest.raises(
            PSSError, match=r"announces action_horizon 4, the map 8 \(field 'actions.horizon'\)"
        ):
            connect_base(url, "fetch-pick-place", obs_map=p)
    finally:
        srv.stop()


def test_a_pss_server_announcing_another_noise_shape_than_the_map_is_refused():
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint
    from pss.remote.generator import connect_base
    from pss.remote.server import PolicyServer

    srv = PolicyServer(
        load_generator(builtin_checkpoint("fetch-pick-place", "diffusion")), port=0
    ).start()
    try:
        with pytest.raises(
            PSSError,
            match=r"the server announces noise_shape \[4, 4\], the map \[50, 32\] \(field 'noise.shape'\)",
        ):
            connect_base(
                f"ws://127.0.0.1:{srv.port}", "fetch-pick-place", obs_map="fetch-pi0-libero"
            )
    finally:
        srv.stop()


def test_probe_train_deploy_against_the_pi0_standin(standin, tmp_path, capsys):
    pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra")
    from pss.cli import main
    from pss.steering.basis import SteeringBasis

    served = ["--server", standin.url, "--obs-map", "fetch-pi0-libero"]
    probe = tmp_path / "probe"
    # N x directions = 4 D: the pooled directions span the 1600 noise coordinates four times
    # over (at N x directions < D the basis stays in their span: 0.04-0.27 of it on live ones)
    rc = main(["probe", "--task", "fetch-pick-place", *served, "--method", "sketch", "--n", "8",
               "--directions", "800", "--out", str(probe)])  # fmt: skip
    err = capsys.readouterr().err
    if rc != 0 and "MUJOCO_GL" in err:
        pytest.skip(f"no offscreen rendering here: {err.strip()}")
    assert rc == 0, err
    spec = json.loads((probe / "spectrum.json").read_text())
    assert spec["D"] == 1600 and spec["method"] == "sketch"
    assert spec["decodes"] == 8 * (2 + 800 + 2 * 8)  # 6,544 against fd's 8 x 1601 = 12,808
    V = SteeringBasis.load(probe / "basis.npz").Vk.reshape(50, 32, -1)
    live = np.zeros((50, 32), bool)
    live[:4, :4] = True
    # the top-8 directions lie in the 16 coordinates the base reads (fd: 1.000 each; a random
    # 8-dim basis: 16 / 1600 = 0.01; measured 0.84-0.99 on random states)
    share = (V[live] ** 2).sum(0)
    assert share.mean() > 0.8 and share.min() > 0.5, share

    run = tmp_path / "session"
    rc = main(["robot", "train", "--sim", "fetch-pick-place", *served, "--probe-method", "sketch",
               "--probe-directions", "8", "--virtual-clock", "--episodes", "2",
               "--warmup-blocks", "1", "--hidden", "16", "16", "--latency-s", "0.3",
               "--waypoints-per-block", "4", "--run-dir", str(run), "--no-progress"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    cfg = json.loads((run / "config.json").read_text())
    assert (
        cfg["train"]["obs_map"] == "fetch-pi0-libero" and cfg["train"]["probe_method"] == "sketch"
    )
    assert json.loads((run / "spectrum.json").read_text())["D"] == 1600
    queries = standin.policy.calls
    rc = main(["robot", "deploy", str(run), "--sim", "fetch-pick-place", "--episodes", "1",
               "--virtual-clock", "--no-progress"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    assert json.loads((run / "deploy" / "deploy.json").read_text())["episodes"] == 1
    assert standin.policy.calls > queries  # the deployment decoded through the stand-in
    # the frozen base through the same server: it renders the camera the map sends
    queries = standin.policy.calls
    rc = main(["robot", "deploy", "--base", "--sim", "fetch-pick-place", *served, "--episodes",
               "1", "--virtual-clock", "--out", str(tmp_path / "base"), "--no-progress"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "base" / "deploy.json").read_text())["episodes"] == 1
    assert standin.policy.calls > queries
