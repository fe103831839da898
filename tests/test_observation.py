"""Observation specs (pss.observation) and what takes them: the replay, the networks, SAC, the
generators' conditioning, the wire's announcement, and checkpoints written before specs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.observation import Feature, ObservationSpec
from pss.rl import SAC, ReplayBuffer, SACConfig
from pss.rl.encoders import ObservationEncoder

TWO = ObservationSpec.vectors(state=5, goal=3)
TINY = SACConfig(hidden=(16, 16), batch_size=8)


def _rows(obs: dict, index) -> dict:
    return {k: v[index] for k, v in obs.items()}


def _two_obs(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"state": rng.normal(size=(n, 5)), "goal": rng.normal(size=(n, 3))}


# ------------------------------------------------------------------------------ the spec
def test_state_is_the_one_feature_case_and_a_bare_array_is_that_feature():
    spec = ObservationSpec.state(4)
    assert spec.is_state and list(spec) == ["state"] and spec.vector_dim == 4
    a = np.arange(8.0).reshape(2, 4)
    d = spec.as_dict(a, batched=True)
    assert list(d) == ["state"] and d["state"].dtype == np.float32
    np.testing.assert_array_equal(d["state"], a.astype(np.float32))
    assert not TWO.is_state and TWO.vector_dim == 8


def test_json_round_trip_keeps_order_and_order_matters():
    spec = ObservationSpec({"wrist": Feature((8, 6, 3), "uint8", "image"), "state": Feature((7,))})
    back = ObservationSpec.from_json(spec.to_json())
    assert back == spec and list(back) == ["wrist", "state"]
    assert ObservationSpec.vectors(goal=3, state=5) != TWO  # same features, other order
    assert hash(back) == hash(spec)


@pytest.mark.parametrize(
    "rec, field",
    [
        ({}, "non-empty mapping"),
        ({"state": [4]}, "feature 'state' must be"),
        ({"state": {"shape": ["x"]}}, "feature 'state' shape must be integers"),
        ({"state": {"shape": [4], "kind": "audio"}}, "kind must be one of"),
        ({"state": {"shape": [4], "dtype": "float64"}}, "dtype must be one of"),
        ({"cam": {"shape": [4, 4, 3], "kind": "image"}}, "uint8 of shape"),
        ({"state": {"shape": [0]}}, "sizes >= 1"),
    ],
)
def test_a_malformed_spec_is_one_line_naming_the_feature(rec, field):
    with pytest.raises(PSSError, match=field) as e:
        ObservationSpec.from_json(rec, "the server's observation_spec")
    assert "\n" not in str(e.value)


def test_as_dict_names_the_feature_that_is_missing_extra_or_misshapen():
    good = _two_obs(3)
    out = TWO.as_dict(good, batched=True)
    assert [v.shape for v in out.values()] == [(3, 5), (3, 3)]
    with pytest.raises(PSSError, match="missing goal"):
        TWO.as_dict({"state": good["state"]}, batched=True)
    with pytest.raises(PSSError, match="unknown extra"):
        TWO.as_dict({**good, "extra": good["goal"]}, batched=True)
    with pytest.raises(PSSError, match=r"feature 'goal' must have shape \[B, 3\], got \[3, 4\]"):
        TWO.as_dict({**good, "goal": np.zeros((3, 4))}, batched=True)
    with pytest.raises(PSSError, match="disagree on the batch size"):
        TWO.as_dict({**good, "goal": np.zeros((2, 3))}, batched=True)
    with pytest.raises(PSSError, match="must be a dict of features"):
        TWO.as_dict(np.zeros((3, 8)), batched=True)
    with pytest.raises(PSSError, match=r"must have shape \[5\]"):
        TWO.as_dict(_rows(good, slice(0, 1)), batched=False)


def test_vector_part_concatenates_in_spec_order():
    obs = _two_obs(4)
    flat = TWO.vector_part(TWO.as_dict(obs, batched=True))
    np.testing.assert_array_equal(flat[:, :5], obs["state"].astype(np.float32))
    np.testing.assert_array_equal(flat[:, 5:], obs["goal"].astype(np.float32))


# ------------------------------------------------------------------------------ networks
def test_the_vector_encoder_has_no_weights():
    enc = ObservationEncoder(TWO)
    assert enc.out_dim == 8 and not list(enc.parameters())
    x = enc({"state": torch.ones(2, 5), "goal": torch.zeros(2, 3)})
    assert x.shape == (2, 8) and x[:, :5].eq(1).all() and x[:, 5:].eq(0).all()
    x = enc({"goal": torch.zeros(2, 3), "state": torch.ones(2, 5)})  # the dict's order differs
    assert x[:, :5].eq(1).all() and x[:, 5:].eq(0).all()
    with pytest.raises(PSSError, match="got one tensor"):
        enc(torch.ones(2, 8))


def test_a_state_sac_keeps_its_weight_names_so_old_checkpoints_load():
    """The encoder adds no parameter: the actor's and critics' state-dict keys are those a run
    written before observation specs saved (``trunk.*`` / ``net.*``)."""
    sac = SAC(ObservationSpec.state(3), 2, 1.5, TINY, seed=0)
    assert all(k.startswith("trunk.") for k in sac.actor.state_dict())
    assert all(k.startswith("net.") for k in sac.critic.state_dict())
    st = sac.state_dict()
    st.pop("observation_spec")  # what a checkpoint from before specs holds
    twin = SAC(ObservationSpec.state(3), 2, 1.5, TINY, seed=5)
    twin.load_state_dict(st)
    obs = np.zeros((2, 3), np.float32)
    np.testing.assert_array_equal(
        twin.act(obs, deterministic=True), sac.act(obs, deterministic=True)
    )
    with pytest.raises(PSSError, match=r"observations \(state float32\[3\]\), not"):
        SAC(ObservationSpec.vectors(a=1, b=2), 2, 1.5, TINY, seed=0).load_state_dict(
            sac.state_dict()
        )


def test_a_width_in_place_of_the_spec_is_refused():
    with pytest.raises(PSSError, match="ObservationSpec.state"):
        SAC(3, 2, 1.5, TINY)  # type: ignore[arg-type]
    with pytest.raises(PSSError, match="ObservationSpec.state"):
        ReplayBuffer(10, 3, 2)  # type: ignore[arg-type]


def test_two_feature_sac_learns_from_dicts_and_matches_the_concatenated_state():
    """Two vector features are the concatenation of their widths: a SAC over {state, goal}
    acts and updates exactly as a state SAC over the concatenated vector (same seed)."""
    two = SAC(TWO, 2, 1.5, TINY, seed=0)
    flat = SAC(ObservationSpec.state(8), 2, 1.5, TINY, seed=0)
    rb2, rbf = ReplayBuffer(100, TWO, 2), ReplayBuffer(100, ObservationSpec.state(8), 2)
    obs, nxt = _two_obs(40, 1), _two_obs(40, 2)
    act = np.random.default_rng(3).uniform(-1, 1, (40, 2))
    rew, done = np.random.default_rng(4).normal(size=40), np.zeros(40)
    rb2.add(obs, act, rew, nxt, done)
    cat = lambda o: np.concatenate([o["state"], o["goal"]], 1)  # noqa: E731
    rbf.add(cat(obs), act, rew, cat(nxt), done)
    g1, g2 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    m_two = two.update(rb2.sample(3, 8, g1))
    m_flat = flat.update(rbf.sample(3, 8, g2))
    assert m_two == m_flat and m_two["critic_loss"] > 0
    np.testing.assert_array_equal(
        two.act(_rows(obs, slice(0, 4)), deterministic=True),
        flat.act(cat(obs)[:4], deterministic=True),
    )


def test_replay_keeps_each_feature_at_its_dtype_and_saves_and_loads_them(tmp_path):
    spec = ObservationSpec({"cam": Feature((2, 2, 3), "uint8", "image"), "state": Feature((3,))})
    rb = ReplayBuffer(6, spec, 1)
    rng = np.random.default_rng(0)
    for i in range(8):
        o = {"cam": rng.integers(0, 256, (1, 2, 2, 3), dtype=np.uint8), "state": np.full((1, 3), i)}
        n = {"cam": o["cam"] // 2, "state": np.full((1, 3), i + 1)}
        rb.add(o, [[i]], [i], n, [0])
    assert rb.frames["cam"].frames.dtype == torch.uint8 and rb.obs["state"].dtype == torch.float32
    b = rb.sample(1, 4, torch.Generator().manual_seed(0))
    assert set(b.obs) == {"cam", "state"} and b.obs["cam"].shape == (1, 4, 2, 2, 3)
    assert torch.equal(b.obs["state"][..., 0], b.reward) and torch.equal(
        b.next_obs["state"][..., 0], b.reward + 1
    )
    assert torch.equal(b.next_obs["cam"], b.obs["cam"] // 2)  # each image with its transition
    rb.save(tmp_path / "r.npz")
    back = ReplayBuffer(6, spec, 1)
    back.load(tmp_path / "r.npz")
    for which in ("obs", "next_obs"):
        assert torch.equal(getattr(rb, which)["state"], getattr(back, which)["state"]), which
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    b1, b2 = rb.sample(2, 5, g1), back.sample(2, 5, g2)
    for which in ("obs", "next_obs"):
        for name in spec:
            assert torch.equal(getattr(b1, which)[name], getattr(b2, which)[name]), (which, name)
    with pytest.raises(PSSError, match=r"observation cam uint8\[2, 2, 3\]"):
        ReplayBuffer(
            6,
            ObservationSpec({"cam": Feature((2, 2, 3), "uint8", "image"), "state": Feature((4,))}),
            1,
        ).load(tmp_path / "r.npz")
    with pytest.raises(PSSError, match="feature 'cam' must be uint8"):
        rb.add(
            {"cam": np.zeros((1, 2, 2, 3)), "state": np.zeros((1, 3))},
            [[0]],
            [0],
            {"cam": np.zeros((1, 2, 2, 3), np.uint8), "state": np.zeros((1, 3))},
            [0],
        )


def test_a_state_replay_file_from_before_specs_loads(tmp_path):
    """The member names a state replay writes are those of the files before specs (obs,
    next_obs), so a resumed old run reads its replay."""
    from pss.utils.common import save_npz

    save_npz(
        tmp_path / "old.npz",
        obs=np.arange(6, dtype=np.float32).reshape(3, 2),
        action=np.zeros((3, 1), np.float32),
        reward=np.arange(3, dtype=np.float32),
        next_obs=np.ones((3, 2), np.float32),
        done=np.zeros(3, np.float32),
        ptr=3,
        size=3,
        capacity=5,
    )
    rb = ReplayBuffer(5, ObservationSpec.state(2), 1)
    rb.load(tmp_path / "old.npz")
    assert len(rb) == 3 and rb.obs["state"][2].tolist() == [4.0, 5.0]
    assert rb.next_obs["state"][:3].eq(1).all() and rb.reward[:3].tolist() == [0.0, 1.0, 2.0]
    assert (rb.ptr, rb.size) == (3, 3)
    rb.save(tmp_path / "new.npz")
    assert set(np.load(tmp_path / "new.npz").files) >= {"obs", "next_obs"}


# ------------------------------------------------------------------------------ generators
def test_a_generator_conditions_on_the_vector_part_of_a_dict():
    from tests.linear_generator import LinearGenerator

    M = np.random.default_rng(0).normal(size=(8, 4))
    gen = LinearGenerator(M, 8, 4, 2, observation_spec=TWO)
    obs, w = _two_obs(3), torch.randn(3, 4)
    flat = np.concatenate([obs["state"], obs["goal"]], 1)
    assert torch.equal(gen.decode(obs, w), gen.decode(flat, w))
    # what the decoder reads: the spec's order, whatever the dict's (Gymnasium sorts its keys)
    from pss.generators.base import conditioning

    backwards = {"goal": obs["goal"], "state": obs["state"]}
    np.testing.assert_array_equal(conditioning(TWO, backwards), flat.astype(np.float32))
    from pss.generators.base import GeneratorInputError

    with pytest.raises(GeneratorInputError, match="argument 'obs' must hold the features"):
        gen.decode({"state": obs["state"]}, w)


def test_base_metadata_spec_must_add_up_to_its_width():
    from pss.generators.base import spec_of

    assert spec_of({}, 7) == ObservationSpec.state(7)
    assert spec_of({"observation_spec": TWO.to_json()}, 8) == TWO
    with pytest.raises(PSSError, match="does not add up to its obs_dim 9"):
        spec_of({"observation_spec": TWO.to_json()}, 9)


def test_a_task_with_named_features_states_its_width():
    from pss.tasks import TASKS, TaskSpec

    assert TASKS["robomimic-can"].observation_spec == ObservationSpec.state(23)
    with pytest.raises(PSSError, match="obs_dim 9 is not the width of its vector features"):
        TaskSpec("t", 9, 2, 10, "fetch", "x", "fetch", observation=TWO)


def test_a_base_reads_its_own_features_of_a_dict_with_a_camera():
    from pss.generators.base import bind_observation_spec, conditioning

    obs = {
        "state": np.ones((2, 5), np.float32),
        "goal": np.zeros((2, 3), np.float32),
        "image.cam": np.zeros((2, 4, 4, 3), np.uint8),
    }
    np.testing.assert_array_equal(conditioning(TWO, obs), TWO.vector_part(TWO.as_dict(
        {k: obs[k] for k in TWO}, batched=True)))  # fmt: skip
    with pytest.raises(PSSError, match="missing goal"):
        conditioning(TWO, {"state": obs["state"], "image.cam": obs["image.cam"]})

    class StateBase:
        obs_dim, metadata = 8, {}

    base = StateBase()
    bind_observation_spec(base, TWO.with_camera("cam", 4))  # the frame is SAC's, not the base's
    assert ObservationSpec.from_json(base.metadata["observation_spec"]) == TWO
    other = StateBase()
    other.metadata = {}
    other.observation_spec = ObservationSpec.vectors(a=4, b=4)
    with pytest.raises(PSSError, match="conditions on"):
        bind_observation_spec(other, TWO.with_camera("cam", 4))
