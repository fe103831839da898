"""Your own env and your own states (pss.envs.external, pss.tasks.register_task, the probe on
recorded observations).

``tests.user_envs:fetch_named`` is Gymnasium-Robotics' FetchPickAndPlace with its observation
cut to the parts the built-in ``fetch-pick-place`` reads, so the built-in base steers it and
every figure must equal the built-in task's, bit for bit: the comparisons are exact."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

import pss.envs  # noqa: F401  - installs the resolver of gym:ENV_ID and module:factory names
from pss.cli import main
from pss.errors import PSSError
from pss.observation import ObservationSpec
from pss.tasks import TASKS, TaskSpec, register_task, task_spec
from tests.tiny_runs import TINY_TRAIN, evals_without_wall

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

MINE = "tests.user_envs:fetch_named"
NAMED = ObservationSpec.vectors(observation=25, desired_goal=3)


def _base_path() -> str:
    from pss.generators.zoo import builtin_checkpoint

    return str(builtin_checkpoint("fetch-pick-place", "diffusion"))


def test_a_factory_task_reads_its_spec_from_the_env():
    spec = task_spec(MINE)
    assert (spec.obs_dim, spec.action_dim, spec.horizon, spec.factory) == (28, 4, 50, MINE)
    assert spec.observation_spec == NAMED  # the OrderedDict's order, not Gymnasium's sorted one


def test_a_gymnasium_id_is_a_task():
    spec = task_spec("gym:Pendulum-v1")
    assert spec.observation_spec == ObservationSpec.state(3)
    assert (spec.action_dim, spec.horizon) == (1, 200)
    from pss.envs import make_env

    env = make_env("gym:Pendulum-v1", horizon=300)  # PSS's limit beyond the env's own
    try:
        o, info = env.reset(seed=0)
        assert o.shape == (3,) and info["is_success"] is False
        for t in range(200):
            o, r, term, trunc, info = env.step(np.zeros(1))
            assert trunc == (t == 199) and not term  # the env's own limit: a truncation
        # the env's action limits (+-2 N m), not the built-in suites' [-1, 1], bound the raw action
        assert env.raw_action_bounds[1].tolist() == [2.0]
    finally:
        env.close()


def test_the_envs_own_termination_is_a_terminal():
    from pss.envs import make_env

    env = make_env("tests.user_envs:ends_at_3")
    try:
        env.reset(seed=0)
        ends = [env.step(np.zeros(4))[2:4] for _ in range(3)]
        assert ends == [(False, False), (False, False), (True, False)]
    finally:
        env.close()


@pytest.mark.parametrize(
    "name, message",
    [
        ("tests.user_envs:no_limit", "states no episode limit"),
        ("tests.user_envs:bad_action", "action space must be a 1-D Box"),
        ("tests.user_envs:missing", "has no callable 'missing'"),
        ("no_such_module_xyz:make", "cannot import module 'no_such_module_xyz'"),
        ("gym:NoSuchEnv-v0", "Gymnasium cannot make 'NoSuchEnv-v0'"),
    ],
)
def test_an_env_that_cannot_be_a_task_is_one_line(name, message):
    with pytest.raises(PSSError, match=message) as e:
        task_spec(name)
    assert "\n" not in str(e.value) and name not in TASKS


def test_register_task_refuses_a_taken_name():
    with pytest.raises(PSSError, match="built in"):
        register_task(TaskSpec("robomimic-lift", 1, 1, 1, "external", "x", ""), replace=True)
    spec = TaskSpec("t-twice", 28, 4, 50, "external", "t", "", factory=MINE)
    try:
        register_task(spec)
        assert register_task(spec) is spec  # the same spec again is fine
        with pytest.raises(PSSError, match="already registered"):
            register_task(TaskSpec("t-twice", 28, 4, 60, "external", "t", "", factory=MINE))
    finally:
        TASKS.pop("t-twice", None)


def test_an_installed_suite_registers_its_tasks_through_its_entry_point(tmp_path, monkeypatch):
    """A distribution on the path whose entry_points.txt names a callable in the pss.tasks
    group: looking up its task runs the callable (importlib.metadata, as pip installs it)."""
    import pss.tasks as tasks

    dist = tmp_path / "my_suite-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-suite\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[pss.tasks]\nmine = tests.user_envs:register_suite\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(tasks, "_suites_loaded", False)
    try:
        spec = task_spec("my-fetch")
        assert spec.factory == MINE and spec.observation_spec == NAMED
        from pss.envs import make_env

        env = make_env("my-fetch")
        try:
            o, _ = env.reset(seed=1)
            assert set(o) == {"observation", "desired_goal"}
        finally:
            env.close()
    finally:
        TASKS.pop("my-fetch", None)


def test_probe_and_train_on_your_env_equal_the_built_in_tasks(tmp_path):
    ck = _base_path()
    for task, extra in ((MINE, ["--checkpoint", ck]), ("fetch-pick-place", [])):
        out = tmp_path / "probe" / task.replace(":", "_")
        assert main(["probe", "--task", task, *extra, "--out", str(out), "--n", "16",
                     "--no-progress"]) == 0  # fmt: skip
    mine, built_in = (
        (tmp_path / "probe" / t / "basis.npz").read_bytes()
        for t in (MINE.replace(":", "_"), "fetch-pick-place")
    )
    assert mine == built_in
    runs = {}
    for task, extra in ((MINE, ["--checkpoint", ck]), ("fetch-pick-place", [])):
        runs[task] = tmp_path / "train" / task.replace(":", "_")
        assert main(["train", "diffusion-fetch-pick-place-pss", "--task", task, *extra,
                     "--run-dir", str(runs[task]), *TINY_TRAIN]) == 0  # fmt: skip
    assert evals_without_wall(runs[MINE]) == evals_without_wall(runs["fetch-pick-place"])


# ------------------------------------------------------------------------------ recorded states
@pytest.fixture(scope="module")
def rollout_probe(tmp_path_factory):
    """The rollout probe of the built-in base (N = 16) and the states it used."""
    from pss.generators.bases import load_frozen_base
    from pss.steering.measure import probe_states

    out = tmp_path_factory.mktemp("rollouts")
    assert main(["probe", "--task", "fetch-pick-place", "--out", str(out), "--n", "16",
                 "--no-progress"]) == 0  # fmt: skip
    gen, _, _ = load_frozen_base("fetch-pick-place")
    return out, probe_states(gen, "fetch-pick-place", 16, 0, 4), gen


def _spectrum(out) -> dict:
    return json.loads((out / "spectrum.json").read_text())


def test_the_probe_on_recorded_states_equals_the_rollouts_it_recorded(rollout_probe, tmp_path):
    out, states, _ = rollout_probe
    np.savez(tmp_path / "states.npz", state=states)
    rec = tmp_path / "rec"
    assert main(["probe", "--checkpoint", _base_path(), "--states", str(tmp_path / "states.npz"),
                 "--out", str(rec), "--n", "16", "--no-progress"]) == 0  # fmt: skip
    assert (rec / "basis.npz").read_bytes() == (out / "basis.npz").read_bytes()
    assert _spectrum(rec)["eigenvalues"] == _spectrum(out)["eigenvalues"]
    # the same states as named features (the goal task's spec), and in the robot's raw units
    np.savez(tmp_path / "named.npz", state=states[:, :25], goal=states[:, 25:])
    named = tmp_path / "named"
    assert main(["probe", "--task", "fetch-pick-place-goal", "--states",
                 str(tmp_path / "named.npz"), "--out", str(named), "--n", "16",
                 "--no-progress"]) == 0  # fmt: skip
    assert (named / "basis.npz").read_bytes() == (out / "basis.npz").read_bytes()


def test_more_recorded_states_than_n_are_drawn_seeded_without_replacement(rollout_probe, tmp_path):
    from pss.steering.measure import recorded_states
    from pss.utils.common import derive_seed

    _, states, gen = rollout_probe
    pool = np.concatenate([states, states[::-1] * 0.5, states[:8] + 0.25])  # 40 distinct rows
    np.savez(tmp_path / "pool.npz", state=pool)
    got = recorded_states(gen, tmp_path / "pool.npz", 16, seed=3)
    idx = np.random.default_rng(derive_seed(3, "probe-states")).choice(40, 16, replace=False)
    np.testing.assert_array_equal(got, pool[np.sort(idx)].astype(np.float32))
    assert len({r.tobytes() for r in got}) == 16  # no row twice


def test_raw_recorded_states_are_normalized_by_the_base(rollout_probe, tmp_path):
    out, states, gen = rollout_probe
    raw = gen.normalization.unnormalize_obs(states.astype(np.float64))
    np.savez(tmp_path / "raw.npz", state=raw)
    rec = tmp_path / "raw"
    assert main(["probe", "--checkpoint", _base_path(), "--states", str(tmp_path / "raw.npz"),
                 "--states-raw", "--out", str(rec), "--n", "16", "--no-progress"]) == 0  # fmt: skip
    np.testing.assert_allclose(
        _spectrum(rec)["eigenvalues"], _spectrum(out)["eigenvalues"], rtol=1e-4, atol=1e-6
    )
    # without the flag the same file is read as normalized: another spectrum
    wrong = tmp_path / "wrong"
    assert main(["probe", "--checkpoint", _base_path(), "--states", str(tmp_path / "raw.npz"),
                 "--out", str(wrong), "--n", "16", "--no-progress"]) == 0  # fmt: skip
    assert _spectrum(wrong)["eigenvalues"] != _spectrum(out)["eigenvalues"]


@pytest.mark.parametrize(
    "arrays, n, message",
    [
        ({"state": np.zeros((10, 28))}, 16, "hold 10 states; pass --n 10 or fewer"),
        ({"state": np.zeros((20, 27))}, 16, r"'state' must have shape \[M, 28\]"),
        ({"state": np.full((20, 28), np.nan)}, 16, "must be finite numbers"),
    ],
)
def test_a_bad_states_file_is_one_line_and_writes_nothing(tmp_path, capsys, arrays, n, message):
    np.savez(tmp_path / "s.npz", **arrays)
    out = tmp_path / "out"
    code = main(["probe", "--checkpoint", _base_path(), "--states", str(tmp_path / "s.npz"),
                 "--out", str(out), "--n", str(n), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code != 0 and len(err.splitlines()) == 1, err
    assert __import__("re").search(message, err), err
    assert not (out / "spectrum.json").exists() and not (out / "basis.npz").exists()


def test_a_named_states_file_missing_a_feature_is_refused(tmp_path, capsys):
    np.savez(tmp_path / "s.npz", state=np.zeros((20, 25)))
    code = main(["probe", "--task", "fetch-pick-place-goal", "--states",
                 str(tmp_path / "s.npz"), "--out", str(tmp_path / "o"), "--n", "16",
                 "--no-progress"])  # fmt: skip
    assert code != 0 and "missing goal" in capsys.readouterr().err


def test_the_module_is_imported_from_the_working_folder(tmp_path, monkeypatch):
    """`pss train --task my_envs:make` from the folder that holds my_envs.py (the console
    script does not put the folder on sys.path itself)."""
    (tmp_path / "my_envs_xyz.py").write_text(
        "from tests.user_envs import fetch_named\n\ndef make(**kw):\n    return fetch_named(**kw)\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    from pss.envs.external import resolve

    assert resolve("my_envs_xyz:make").observation_spec == NAMED


@pytest.mark.slow
def test_stable_baselines3_trains_on_the_latent_env_of_your_env():
    """docs/design.md's recipe: SB3's SAC (MultiInputPolicy, for the Dict observation) on the
    latent env of a factory task; the chunk it executes is the base's decode of the noise at
    the observation's features concatenated in the task's order."""
    import torch

    sb3 = pytest.importorskip("stable_baselines3", reason="needs the dev extra (stable-baselines3)")
    from pss.envs import ChunkEnv, make_env
    from pss.generators import load_generator
    from pss.steering.basis import make_basis
    from pss.steering.latent_env import LatentActionEnv
    from pss.steering.latent_map import LatentMap
    from pss.steering.probe import response_spectrum

    gen = load_generator(_base_path())
    spectrum = response_spectrum(
        gen, np.zeros((8, 28), np.float32), np.random.default_rng(0).normal(size=(8, 16))
    )
    env = LatentActionEnv(
        ChunkEnv(make_env(MINE, normalization=gen.normalization), gen.horizon),
        LatentMap(gen, make_basis(spectrum, 8), 1.5),
    )
    model = sb3.SAC("MultiInputPolicy", env, learning_starts=50, batch_size=32,
                    policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu")  # fmt: skip
    model.learn(total_timesteps=200)
    obs, _ = env.reset(seed=0)
    a, _ = model.predict(obs, deterministic=True)
    _, _, _, _, info = env.step(a)
    flat = np.concatenate([obs["observation"], obs["desired_goal"]])[None]
    ref = gen.decode(torch.as_tensor(flat), torch.as_tensor(info["noise"][None]))[0]
    np.testing.assert_allclose(info["chunk"], ref.numpy(), atol=1e-6)
