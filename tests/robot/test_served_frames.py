"""A visual base over openpi's wire (`pss serve`): its frames travel as uint8 arrays beside the
state, one per row, in batched and one-row requests; the remote decode equals the local one;
a missing or malformed frame is one error reply and the connection stays open."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from tests.generators.test_visual_base import CAM, FEATURE, SIZE, observation, visual_config

pytest.importorskip("websockets", reason="needs the robot extra (websockets)")


@pytest.fixture()
def visual():
    from pss.data.normalization import Normalization
    from pss.generators.checkpoint import make_generator

    gen = make_generator(visual_config())
    gen.normalization = Normalization.from_data(np.random.randn(20, 5), np.random.randn(20, 2))
    gen.metadata["checkpoint_hash"] = "visual-test"
    return gen


@pytest.fixture()
def served(visual):
    from pss.remote.server import PolicyServer

    srv = PolicyServer(visual, "127.0.0.1", 0, max_rows=2).start()  # requests of 2 rows at most
    yield srv
    srv.stop()


def test_frames_travel_per_row_and_the_remote_decode_equals_the_local_one(served, visual):
    from pss.generators.base import camera_options
    from pss.remote.generator import RemoteGenerator

    r = RemoteGenerator(f"ws://127.0.0.1:{served.port}")
    assert r.observation_spec == visual.observation_spec
    assert camera_options(r) == {"camera": CAM, "image_size": SIZE}  # envs render its camera
    obs, w = observation(n=5, seed=3), torch.randn(5, 4)  # 3 requests: 2 + 2 + 1 rows
    torch.testing.assert_close(r.decode(obs, w), visual.decode(obs, w), atol=1e-6, rtol=0)
    # each row's own frame: the same rows with their frames swapped decode differently
    swapped = {**obs, FEATURE: obs[FEATURE][::-1].copy()}
    torch.testing.assert_close(r.decode(swapped, w), visual.decode(swapped, w), atol=1e-6, rtol=0)
    assert not torch.allclose(r.decode(swapped, w), r.decode(obs, w))
    r.close()


def test_one_row_requests_carry_one_frame_each(served, visual):
    from pss.remote.client import PolicyClient

    c = PolicyClient(f"ws://127.0.0.1:{served.port}")
    c.batched = False  # as an openpi server is asked: one observation a request
    obs, w = observation(n=3, seed=4), torch.randn(3, 4)
    out = c.infer(obs["state"], w.numpy(), features={FEATURE: obs[FEATURE]})
    torch.testing.assert_close(torch.from_numpy(out), visual.decode(obs, w), atol=1e-6, rtol=0)
    c.close()


def test_a_missing_or_malformed_frame_is_one_error_and_the_connection_stays(served, visual):
    from pss.remote.client import PolicyClient

    c = PolicyClient(f"ws://127.0.0.1:{served.port}")
    obs = observation(n=2)
    with pytest.raises(PSSError, match=r"has no 'image.cam'.*uint8 \[2, 16, 16, 3\]"):
        c.infer(obs["state"], np.zeros((2, 4), np.float32))
    with pytest.raises(
        PSSError, match=r"'image.cam' must be uint8 of shape \[2, 16, 16, 3\], got float32"
    ):
        c.infer(obs["state"], np.zeros((2, 4), np.float32),
                features={FEATURE: obs[FEATURE].astype(np.float32)})  # fmt: skip
    # the connection is still open: a good request is answered
    out = c.infer(obs["state"], np.zeros((2, 4), np.float32), features={FEATURE: obs[FEATURE]})
    assert out.shape == (2, 2, 2)
    c.close()


def test_a_served_visual_base_bound_to_named_features_decodes_as_the_local_one(visual):
    from pss.generators.base import bind_observation_spec
    from pss.observation import ObservationSpec
    from pss.remote.generator import RemoteGenerator
    from pss.remote.server import PolicyServer

    bind_observation_spec(visual, ObservationSpec.vectors(robot=3, goal=2))
    srv = PolicyServer(visual, "127.0.0.1", 0).start()
    try:
        r = RemoteGenerator(f"ws://127.0.0.1:{srv.port}")
        assert list(r.observation_spec) == ["robot", "goal", FEATURE]
        o = observation(n=3, seed=6)
        named = {"robot": o["state"][:, :3], "goal": o["state"][:, 3:], FEATURE: o[FEATURE]}
        w = torch.randn(3, 4)
        torch.testing.assert_close(r.decode(named, w), visual.decode(named, w), atol=1e-6, rtol=0)
        r.close()
    finally:
        srv.stop()


def test_a_remote_visual_base_refuses_a_bare_state_in_one_line(served):
    from pss.generators.base import GeneratorInputError
    from pss.remote.generator import RemoteGenerator

    r = RemoteGenerator(f"ws://127.0.0.1:{served.port}")
    with pytest.raises(GeneratorInputError, match="the served base reads camera frames"):
        r.decode(np.zeros((1, 5), np.float32), np.zeros((1, 4), np.float32))
    with pytest.raises(GeneratorInputError, match=r"missing image.cam"):
        r.decode({"state": np.zeros((1, 5), np.float32)}, np.zeros((1, 4), np.float32))
    r.close()


def test_noises_for_one_visual_observation_share_its_frame(served, visual):
    """``state [obs_dim]``, one frame and ``noise [N, D]`` in one request: the server repeats
    the observation, frame included, for each noise (what a probe sends)."""
    from pss.remote.wire import pack, unpack
    from tests.robot.test_server import _raw

    ws, _ = _raw(f"ws://127.0.0.1:{served.port}")
    obs, w = observation(n=1, seed=5), torch.randn(2, 4)
    ws.send(pack({"state": obs["state"][0], FEATURE: obs[FEATURE][0], "noise": w.numpy()}))
    out = unpack(ws.recv(timeout=10))["actions"]
    rows = {k: np.repeat(v, 2, 0) for k, v in obs.items()}
    torch.testing.assert_close(torch.from_numpy(out), visual.decode(rows, w), atol=1e-6, rtol=0)
    other = {k: v.copy() for k, v in rows.items()}
    other[FEATURE] = 255 - other[FEATURE]  # another frame, the same state: another chunk
    assert not torch.allclose(torch.from_numpy(out), visual.decode(other, w))
    ws.close()
