"""Observation maps (pss.remote.obs_map): the shipped openpi layouts build the requests openpi's
own examples send (checked against openpi-client's resize_with_pad), the chunk is the robot's
slice of pi0's padded actions, and every bad map or observation is one line naming its field."""

import json

import numpy as np
import pytest

from pss.errors import PSSError
from pss.remote.obs_map import SHIPPED, ObservationMap

image_tools = pytest.importorskip(
    "openpi_client.image_tools", reason="needs the dev extra (openpi-client)"
)


def _frames(rng, *shape):
    return rng.integers(0, 256, shape, dtype=np.uint8)


def test_the_libero_map_sends_what_openpis_libero_example_sends():
    m = ObservationMap.load("openpi-libero")
    rng = np.random.default_rng(0)
    agent, wrist = _frames(rng, 256, 256, 3), _frames(rng, 256, 256, 3)
    state = rng.normal(size=8)  # float64: the map sends float32
    noise = rng.normal(size=(50, 32)).astype(np.float32)
    req = m.request(
        {"image.agentview": agent, "image.robot0_eye_in_hand": wrist, "state": state}, noise
    )
    assert set(req) == {
        "observation/image",
        "observation/wrist_image",
        "observation/state",
        "prompt",
        "noise",
    }
    # openpi's examples/libero/main.py: turned 180 degrees, then resize_with_pad to 224
    np.testing.assert_array_equal(
        req["observation/image"], image_tools.resize_with_pad(agent[::-1, ::-1], 224, 224)
    )
    np.testing.assert_array_equal(
        req["observation/wrist_image"], image_tools.resize_with_pad(wrist[::-1, ::-1], 224, 224)
    )
    assert req["observation/image"].dtype == req["observation/wrist_image"].dtype == np.uint8
    assert req["observation/state"].dtype == np.float32
    np.testing.assert_array_equal(req["observation/state"], state.astype(np.float32))
    shipped = json.loads((SHIPPED / "openpi-libero.json").read_text())
    assert req["prompt"] == shipped["request"]["prompt"]["value"]
    # the order openpi's example uses: turned first, then resized with pad (the padding of a
    # 251 x 256 frame is not symmetric, so the other order gives another image)
    odd = _frames(rng, 251, 256, 3)
    m2 = ObservationMap.from_dict(
        {
            "request": {
                "i": {
                    "from": "image.c",
                    "shape": [251, 256, 3],
                    "rotate": 180,
                    "resize": [224, 224],
                }
            }
        }
    )
    got = m2.request({"image.c": odd}, None)["i"]
    np.testing.assert_array_equal(got, image_tools.resize_with_pad(odd[::-1, ::-1], 224, 224))
    assert not np.array_equal(got, image_tools.resize_with_pad(odd, 224, 224)[::-1, ::-1])
    np.testing.assert_array_equal(req["noise"], noise)
    assert m.observation_spec.vector_dim == 8
    assert list(m.observation_spec.image_features) == [
        "image.agentview",
        "image.robot0_eye_in_hand",
    ]
    # pi0 answers [50, 32] (or [50, 7] after LiberoOutputs); the robot takes the first 7 columns
    acts = rng.normal(size=(50, 32)).astype(np.float32)
    np.testing.assert_array_equal(m.chunk(acts, None, "ws://x"), acts[:, :7])
    np.testing.assert_array_equal(m.chunk(acts[:, :7], None, "ws://x"), acts[:, :7])
    with pytest.raises(
        PSSError, match=r"sent 'actions' of shape \[10, 32\]; the observation map expects \[50, A\]"
    ):
        m.chunk(acts[:10], None, "ws://x")


def test_the_aloha_map_nests_its_cameras_channel_first():
    m = ObservationMap.load("openpi-aloha")
    rng = np.random.default_rng(1)
    cams = {c: _frames(rng, 480, 640, 3) for c in ("cam_high", "cam_left_wrist", "cam_right_wrist")}
    obs = {f"image.{c}": f for c, f in cams.items()} | {
        "state": rng.normal(size=14).astype(np.float32)
    }
    req = m.request(obs, None)
    assert set(req) == {"state", "images", "prompt"} and "noise" not in req
    assert set(req["images"]) == set(cams)
    for c, f in cams.items():  # openpi's aloha_real: resize_with_pad to 224, then CHW
        want = np.transpose(image_tools.resize_with_pad(f, 224, 224), (2, 0, 1))
        np.testing.assert_array_equal(req["images"][c], want)
        assert req["images"][c].shape == (3, 224, 224) and req["images"][c].dtype == np.uint8
        assert req["images"][c].flags.c_contiguous
    np.testing.assert_array_equal(req["state"], obs["state"])
    assert req["prompt"] == "fold the towel"
    acts = rng.normal(size=(3, 50, 32)).astype(np.float32)
    np.testing.assert_array_equal(m.chunk(acts, 3, "ws://x"), acts[:, :, :14])


def _map(tmp_path, **change):
    raw = json.loads((SHIPPED / "fetch-pi0-libero.json").read_text())
    for path, value in change.items():
        node = raw
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[k]
        if value is None:
            del node[keys[-1]]
        else:
            node[keys[-1]] = value
    p = tmp_path / "map.json"
    p.write_text(json.dumps(raw))
    return p


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"request.prompt": {"value": 3}},
            r"field 'request.prompt.value' \(the prompt\) must be a string, got int",
        ),
        (
            {"request.observation/state": {"from": "state", "shape": [28], "size": 2}},
            r"'request.observation/state' has unknown entries \['size'\]",
        ),
        (
            {"request.observation/image.layout": "WHC"},
            r"'request.observation/image.layout' must be one of HWC, CHW",
        ),
        (
            {"request.observation/image.shape": [64, 64]},
            r"'request.observation/image.shape' of camera image.external_camera_0 must be \[H, W, 3\]",
        ),
        (
            {"request.observation/wrist_image.shape": [32, 32, 3]},
            r"feature image.external_camera_0 is \[64, 64, 3\] elsewhere",
        ),
        ({"actions.use": [4, 2]}, r"field 'actions.use' must be \[start, stop\] with stop > start"),
        (
            {"actions.use": [0, 40]},
            r"'actions.use' \[0, 40\] reaches past the server's action width 32",
        ),
        ({"noise.shape": [50, 0]}, r"field 'noise.shape' must be a list of integers >= 1"),
        ({"normalised": True}, r"unknown fields \['normalised'\]"),
        (
            {"request.observation/state": {"from": "state", "shape": [28], "resize": [2, 2]}},
            r"'resize' and 'layout' apply to cameras",
        ),
        (
            {"request.observation/image.rotate": 90},
            r"'request.observation/image.rotate' must be 0 or 180",
        ),
        (
            {"request.observation/image.dtype": "float16"},
            r"'request.observation/image.dtype' must be one of uint8",
        ),
        (
            {"request.prompt": {"value": "go", "from": "state"}},
            r"exactly one of 'from' \(a PSS feature\) or 'value'",
        ),
        ({"request": {"prompt": {"value": "go"}}}, r"'request' must map at least one PSS feature"),
        ({"actions.steps": 60}, r"'actions.steps' \(60\) exceeds the server's chunk of 50"),
        ({"noise.batch": 0}, r"field 'noise.batch' must be an integer >= 1, got 0"),
        ({"normalized": "no"}, r"field 'normalized' must be true or false"),
    ],
)
def test_a_bad_map_is_one_line_naming_its_field(tmp_path, change, message):
    with pytest.raises(PSSError, match=message) as e:
        ObservationMap.load(_map(tmp_path, **change))
    assert "\n" not in str(e.value)


def test_a_bad_observation_is_one_line_naming_the_feature(tmp_path):
    m = ObservationMap.load("fetch-pi0-libero")
    rng = np.random.default_rng(2)
    good = {"image.external_camera_0": _frames(rng, 64, 64, 3), "state": np.zeros(28, np.float32)}
    assert m.request(good, None)["observation/image"].shape == (224, 224, 3)
    cases = [
        (
            {"state": good["state"]},
            r"'request.observation/image.from': the observation has no feature 'image.external_camera_0'",
        ),
        (
            {**good, "image.external_camera_0": _frames(rng, 48, 48, 3)},
            r"feature 'image.external_camera_0' must be uint8 of shape \[64, 64, 3\] for 'observation/image', got uint8 \[48, 48, 3\]",
        ),
        (
            {**good, "image.external_camera_0": good["image.external_camera_0"].astype(np.float32)},
            r"must be uint8 of shape \[64, 64, 3\].*got float32",
        ),
        ({**good, "state": np.zeros(27, np.float32)}, r"feature 'state' must be of shape \[28\]"),
        ({**good, "state": np.full(28, np.nan, np.float32)}, r"feature 'state' holds NaN or inf"),
    ]
    for obs, message in cases:
        with pytest.raises(PSSError, match=message) as e:
            m.request(obs, None)
        assert "\n" not in str(e.value)
    with pytest.raises(
        PSSError,
        match=r"noise of shape \[16\] does not fit the map's field 'noise.shape' \[50, 32\]",
    ):
        m.request(good, np.zeros(16, np.float32))
    assert m.request(good, np.zeros((3, 50, 32)))["noise"].shape == (3, 50, 32)
    with pytest.raises(PSSError, match=r"noise of shape \[2, 3, 50, 32\]"):
        m.request(good, np.zeros((2, 3, 50, 32)))
    with pytest.raises(
        PSSError,
        match=r"no map file 'nope.json'.*shipped map: fetch-pi0-libero, openpi-aloha, openpi-libero",
    ):
        ObservationMap.load("nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(PSSError, match=r"is not valid json"):
        ObservationMap.load(bad)


def test_a_toml_map_reads_as_its_json_twin(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(
        'name = "t"\n[request."observation/state"]\nfrom = "state"\nshape = [3]\n'
        '[request.prompt]\nvalue = "go"\n[noise]\nshape = [2, 4]\n[actions]\nuse = [0, 2]\n'
    )
    twin = tmp_path / "m.json"
    twin.write_text(json.dumps({
        "name": "t",
        "request": {"observation/state": {"from": "state", "shape": [3]}, "prompt": {"value": "go"}},
        "noise": {"shape": [2, 4]},
        "actions": {"use": [0, 2]},
    }))  # fmt: skip
    m, j = ObservationMap.load(p), ObservationMap.load(twin)
    assert (m.rules, m.digest, m.noise_shape, m.use) == (j.rules, j.digest, j.noise_shape, j.use)
    assert m.noise_shape == (2, 4) and m.use == (0, 2) and m.observation_spec.vector_dim == 3
    req = m.request({"state": np.arange(3, dtype=np.float32)}, np.zeros((2, 4)))
    assert (
        req["prompt"] == "go" and req["noise"].dtype == np.float32 and req["noise"].shape == (2, 4)
    )


def test_the_client_sends_the_noise_in_the_shape_the_base_takes():
    """``PolicyClient.infer``'s ``noise_shape`` wins over the server's announced shape, reshapes
    row-major, and a shape of another size is one line."""
    from pss.remote.client import PolicyClient

    sent = []
    c = object.__new__(PolicyClient)
    c.meta, c.batched, c.state_key, c.url = (
        {"noise_shape": [16], "max_rows": 2},
        True,
        "state",
        "ws://x",
    )
    c._actions = lambda msg, b: (sent.append(msg), np.zeros((len(msg["state"]), 4, 4)))[1]
    w = np.arange(48, dtype=np.float32).reshape(3, 16)
    assert c.infer(np.zeros((3, 28)), w, noise_shape=(4, 4)).shape == (3, 4, 4)
    assert [m["noise"].shape for m in sent] == [(2, 4, 4), (1, 4, 4)]
    np.testing.assert_array_equal(np.concatenate([m["noise"] for m in sent]).reshape(3, 16), w)
    sent.clear()
    c.infer(np.zeros((3, 28)), w)  # the announced shape
    assert [m["noise"].shape for m in sent] == [(2, 16), (1, 16)]
    with pytest.raises(PSSError, match=r"cannot take the shape \[5, 3\]"):
        c.infer(np.zeros((3, 28)), w, noise_shape=(5, 3))
