"""Training runs: a killed-and-resumed run reproduces the uninterrupted one; every preset runs."""

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

from pss.cli import main
from pss.data.normalization import Normalization
from pss.envs import task_spec
from pss.experiments.runner import train
from pss.generators import BackboneConfig, GeneratorConfig, make_generator, save_generator
from pss.learning.presets import PRESETS, preset
from pss.learning.rewards import survival_margin
from pss.observation import ObservationSpec
from pss.rl.sac import SAC, SACConfig
from pss.steering.basis import make_basis
from pss.steering.probe import response_spectrum

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

TINY_SAC = SACConfig(hidden=(32, 32), batch_size=32)


def tiny_fetch(run_dir, **kw):
    cfg = preset("diffusion-fetch-pick-place-pss")
    base = dict(
        n_envs=2,
        total_env_steps=480,
        eval_every=160,
        eval_episodes=4,
        eval_n_envs=2,
        warmup_steps=10,
        updates_per_vector_step=1.0,
        sac=TINY_SAC,
        probe_n=8,
        replay_capacity=5000,
        log_every=80,
        run_dir=run_dir,
        progress=False,
        device="cpu",
    )
    base.update(kw)
    return dataclasses.replace(cfg, **base)


def evals_without_wall(path):
    rows = list(csv.DictReader(open(path)))
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_killed_run_resumes_to_the_same_evals(tmp_path, monkeypatch):
    full = train(tiny_fetch(tmp_path / "full"))
    calls = {"n": 0}
    real = SAC.update

    def dying(self, b):
        calls["n"] += 1
        if calls["n"] == 25:  # inside the second evaluation interval
            raise KeyboardInterrupt
        return real(self, b)

    monkeypatch.setattr(SAC, "update", dying)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_fetch(tmp_path / "part"))
    monkeypatch.setattr(SAC, "update", real)
    n_rows = len(list(csv.DictReader(open(tmp_path / "part" / "evals.csv"))))
    assert 1 <= n_rows < 4  # killed part-way
    part = train(tiny_fetch(tmp_path / "part"))  # the same command resumes
    a, b = evals_without_wall(full / "evals.csv"), evals_without_wall(part / "evals.csv")
    assert len(a) == 4 and a == b
    sa = torch.load(full / "checkpoints" / "latest.pt", weights_only=True)["sac"]["actor"]
    sb = torch.load(part / "checkpoints" / "latest.pt", weights_only=True)["sac"]["actor"]
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], atol=0, rtol=0)


def test_a_stop_request_swallowed_in_training_ends_the_run_at_the_next_step(tmp_path, monkeypatch):
    """A sweep's stop signal that landed where Python ignores exceptions (a ``__del__``) leaves
    only the request behind: the training loop raises it at the top of its next iteration (one
    vector step after the evaluation that set it here), so the run stops at its checkpoint
    instead of training on. Evaluation's own check: tests/experiments/test_evaluate.py."""
    import threading

    from pss.utils import stopping

    monkeypatch.setattr(stopping, "_requested", threading.Event())

    def request_after_first_eval(name):
        if name == "evals":
            stopping._requested.set()  # as the handler does before its raise is swallowed

    with pytest.raises(KeyboardInterrupt):
        train(tiny_fetch(tmp_path / "r"), on_write=request_after_first_eval)
    assert len(list(csv.DictReader(open(tmp_path / "r" / "evals.csv")))) == 1
    events = [json.loads(x)["event"] for x in open(tmp_path / "r" / "metrics.jsonl")]
    assert "train" not in events  # stopped before any training step (one is logged every 80)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """One small trained run shared by the run-folder tests (two evaluations, 160 env steps)."""
    return train(tiny_fetch(tmp_path_factory.mktemp("run") / "r", total_env_steps=160))


def test_run_folder_layout_and_eval_run(small_run, capsys):
    out = small_run
    for name in (
        "config.json",
        "metrics.jsonl",
        "evals.csv",
        "basis.npz",
        "spectrum.json",
        "spectrum.png",
        "curve.png",
        "checkpoints/latest.pt",
        "checkpoints/best_actor.pt",
    ):
        assert (out / name).exists(), name
    # exactly one replay file, the one the manifest names
    from pss.learning.learner import load_run_checkpoint

    replays = sorted(p.name for p in (out / "checkpoints").glob("replay*.npz"))
    assert replays == [load_run_checkpoint(out / "checkpoints" / "latest.pt")["replay_file"]]
    assert (out / "tb").is_dir()
    rows = list(csv.DictReader(open(out / "evals.csv")))
    assert rows[0].keys() >= {
        "env_steps",
        "success_rate",
        "n_episodes",
        "ci_low",
        "ci_high",
        "wall_s",
    }
    steps = [int(r["env_steps"]) for r in rows]
    assert (
        steps[0] == 0 and 160 <= steps[1] < 160 + 8
    )  # evaluated at the first vector step past 160
    assert all(int(r["n_episodes"]) == 4 for r in rows)
    import json

    # the run's actor after 160 steps, evaluated again: the counters come from the checkpoint
    assert (
        main(["eval", str(out), "--episodes", "3", "--n-envs", "2", "--json", "--no-progress"]) == 0
    )
    res = json.loads(capsys.readouterr().out)
    assert res["actor_env_steps"] == steps[1] and res["successes"] <= 3
    assert res["env_steps"] >= 3 * 4  # at least one chunk per episode
    assert res["mean_length"] == pytest.approx(res["env_steps"] / 3)


def test_checkpoint_holds_the_learner_state(small_run):
    from pss.learning.learner import load_run_checkpoint

    st = load_run_checkpoint(small_run / "checkpoints" / "latest.pt")  # weights_only=True
    c = st["counters"]
    assert 160 <= c["env_steps"] < 168 and c["transitions"] == 2 * c["steps"]
    # warm-up of 10 vector steps, then 1 gradient step per vector step
    assert st["sac"]["updates"] == c["steps"] - 10
    assert st["extra"]["schedule"]["segment"] == 2


def test_changed_config_refuses_to_resume(small_run):
    from pss.errors import PSSError

    with pytest.raises(PSSError, match=r"different \['k'\]"):
        train(tiny_fetch(small_run, total_env_steps=160, k=4))


def test_survival_margin_is_logged(small_run):
    import json

    init = [json.loads(x) for x in open(small_run / "metrics.jsonl") if '"init"' in x][0]
    # reward -1 per step, H = 4: the per-query penalty is 4; alpha0 * H0 must be compared with it
    assert init["train/survival_margin"] == pytest.approx(
        4 - 1.0 * init["train/initial_entropy"], abs=1e-3
    )
    # H0 of the untrained actor (std 1, mean ~0 at init) in the unit box: ~0.67 nats per
    # coordinate for k = 8, not 8 x (0.67 + log 1.5) as a scaled-box log pi would give
    assert 8 * 0.55 < init["train/initial_entropy"] < 8 * 0.75


def test_a_run_checkpoint_with_pickled_code_is_refused(small_run, tmp_path, capsys):
    import shutil

    from pss.errors import PSSError
    from pss.learning.learner import load_run_checkpoint

    class Evil:
        def __reduce__(self):
            return (print, ("this must never run",))

    run = tmp_path / "received"  # a run folder someone sent, its latest.pt replaced
    shutil.copytree(small_run, run)
    bad = run / "checkpoints" / "latest.pt"
    torch.save({"format": "pss-run", "sac": Evil()}, bad)
    with pytest.raises(PSSError, match=r"pickled Python objects \(print\)") as e:
        load_run_checkpoint(bad)
    assert "\n" not in str(e.value)
    assert main(["eval", str(run), "--episodes", "2", "--n-envs", "1", "--no-progress"]) == 2
    out, err = capsys.readouterr()
    assert "this must never run" not in out + err
    assert err.count("\n") == 1 and "refused" in err and "weights_only" not in err


def _tiny_checkpoint(tmp_path, task, family):
    spec = task_spec(task)
    cfg = GeneratorConfig(
        family=family,
        backbone=BackboneConfig(
            obs_dim=spec.obs_dim,
            horizon=4,
            action_dim=spec.action_dim,
            time_dim=8,
            mlp_dims=(16, 16, 16),
        ),
    )
    norm = Normalization(
        -np.ones(spec.obs_dim) * 2,
        np.ones(spec.obs_dim) * 2,
        -np.ones(spec.action_dim),
        np.ones(spec.action_dim),
    )
    torch.manual_seed(0)
    gen = make_generator(cfg, normalization=norm, metadata={"task": spec.name})
    path = tmp_path / f"{task}_{family}.pt"
    save_generator(gen, path)
    from pss.generators import load_generator

    gen = load_generator(path)
    spec_ = response_spectrum(
        gen,
        np.zeros((4, spec.obs_dim), np.float32),
        np.random.default_rng(0).normal(size=(4, 28)),
        checkpoint_hash=gen.metadata["checkpoint_hash"],
    )
    make_basis(spec_, 8).save(tmp_path / f"{task}_{family}_basis.npz")
    return path, tmp_path / f"{task}_{family}_basis.npz"


@pytest.mark.parametrize("name", [n for n in PRESETS if "fetch" not in n])
def test_paper_presets_state_the_papers_numbers(name):
    """SPEC sections 4-5 (and DSRL's defaults for what the paper leaves open), field by field."""
    cfg = preset(name)
    family, task, mode = name.split("-")[:3]
    cpu = name.endswith("-cpu")
    assert cfg.task == f"robomimic-{task}" and cfg.family == family and cfg.mode == mode
    assert cfg.n_envs == 4 and cfg.k == 8 and cfg.warmup_steps == 1500
    assert cfg.sac.gamma == (0.999 if task == "square" else 0.99)
    assert cfg.sac.init_temperature == 1.0
    if cpu:
        # the -cpu fix of the Can collapse (docs/robomimic.md): bound 1.0, +1/2 nat per dimension
        assert cfg.bound == 1.0
        assert (cfg.sac.target_entropy, cfg.sac.target_entropy_per_dim) == (None, 0.5)
    else:
        assert cfg.bound == (1.0 if (family, task, mode) == ("flow", "square", "pss") else 1.5)
        assert (cfg.sac.target_entropy, cfg.sac.target_entropy_per_dim) == (0.0, None)
    assert (cfg.sac.activation, cfg.sac.layernorm, cfg.sac.batch_size) == ("Tanh", True, 256)
    assert (cfg.sac.actor_lr, cfg.sac.critic_lr, cfg.sac.alpha_lr, cfg.sac.tau) == (
        3e-4,
        3e-4,
        3e-4,
        0.005,
    )
    assert cfg.end_on_success is False and cfg.updates_per_transition is None
    if cpu:
        assert cfg.sac.hidden == (256, 256, 256) and cfg.updates_per_vector_step == 8.0
        assert (cfg.total_env_steps, cfg.eval_every, cfg.eval_episodes) == (150_000, 25_000, 100)
    else:
        assert cfg.sac.hidden == (2048, 2048, 2048)
        # DSRL's utd: gradient steps per vector step of 4 envs (7.5 / 5 per transition)
        assert cfg.updates_per_vector_step == (30.0 if task == "lift" else 20.0)
        assert cfg.gradient_steps_per_vector_step == cfg.updates_per_vector_step
        assert cfg.eval_every == (64_000 if task == "square" else 48_000)
        assert cfg.eval_episodes == 200
        long = task == "square" or (family, task) == ("flow", "lift")
        assert cfg.total_env_steps == (4_000_000 if long else 2_000_000)


def test_the_literal_update_reading_is_four_times_dsrls():
    cfg = dataclasses.replace(preset("diffusion-can-pss"), updates_per_transition=20.0)
    assert cfg.gradient_steps_per_vector_step == 80.0  # 20 per transition x 4 envs


def test_train_config_defaults_are_the_diffusion_lift_pss_preset():
    from pss.learning.config import TrainConfig

    assert TrainConfig() == preset("diffusion-lift-pss")


def test_train_help_states_the_update_unit(capsys):
    assert main(["train", "diffusion-can-pss", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--updates-per-vector-step" in out and "gradient steps per *vector* step" in out
    assert "--updates-per-transition" in out


def test_estimate_only_prints_the_cost_and_suggests_the_cpu_variant(tmp_path, capsys):
    pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
    ck, _ = _tiny_checkpoint(tmp_path, "robomimic-can", "diffusion")
    args = [
        "train",
        "diffusion-can-pss",
        "--checkpoint",
        str(ck),
        "--estimate-only",
        "--device",
        "cpu",
    ]
    assert main(args + ["--run-dir", str(tmp_path / "r")]) == 0
    err = " ".join(capsys.readouterr().err.split())
    # 2M env steps / (4 envs x H 4) = 125,000 vector steps; (125,000 - 1,500) x 20 = 2,470,000
    assert "2,000,000 env steps" in err and "~125,000 vector steps" in err
    assert "~2,470,000 gradient steps (20 per vector step" in err
    assert "42 evaluations x 200 episodes" in err
    assert "pss train diffusion-can-pss-cpu" in err  # days on a CPU
    assert not (tmp_path / "r").exists()  # nothing written


def test_the_estimate_counts_the_frozen_base_evaluation_of_a_run_not_yet_begun(tmp_path):
    pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
    from pss.experiments.cost import describe, estimate_cost
    from pss.generators.checkpoint import load_generator

    ck, _ = _tiny_checkpoint(tmp_path, "robomimic-can", "diffusion")
    gen = load_generator(ck, device="cpu")
    cfg = dataclasses.replace(preset("diffusion-can-pss-cpu"), checkpoint=ck, eval_base=True)
    fresh = estimate_cost(cfg, gen, torch.device("cpu"))
    assert fresh.base_evaluations == 1
    n = fresh.evaluations
    assert fresh.eval_s == pytest.approx((n + 1) * cfg.eval_episodes * fresh.eval_episode_s)
    assert (
        f"{n} evaluations x {cfg.eval_episodes} episodes (plus one of the frozen base)"
        in (describe(fresh, cfg, torch.device("cpu"))[0])
    )
    # a resumed run evaluated its base before its first vector step, a run without eval_base
    # never does, and the runner says when the base is evaluated already (or shared by its sweep)
    resumed = estimate_cost(cfg, gen, torch.device("cpu"), done_env_steps=4000)
    without = estimate_cost(dataclasses.replace(cfg, eval_base=False), gen, torch.device("cpu"))
    done = estimate_cost(cfg, gen, torch.device("cpu"), base_pending=False)
    for est in (resumed, without, done):
        assert est.base_evaluations == 0
        assert "frozen base" not in describe(est, cfg, torch.device("cpu"))[0]
        assert est.eval_s == pytest.approx(est.evaluations * cfg.eval_episodes * est.eval_episode_s)


# What differs between presets in code: the task (simulator), the family (sampler), the mode
# (latent map) and the bound; these five runs cover each value at least once.
SMOKE = [
    "diffusion-lift-pss",
    "flow-lift-full",
    "diffusion-can-full",
    "flow-square-pss",
    "diffusion-square-full-cpu",
]


@pytest.mark.slow
@pytest.mark.parametrize("name", SMOKE)
def test_presets_run_end_to_end(name, tmp_path):
    pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
    cfg = preset(name)
    ck, basis = _tiny_checkpoint(tmp_path, cfg.task, cfg.family)
    args = [
        "train",
        name,
        "--checkpoint",
        str(ck),
        "--total-env-steps",
        "120",
        "--n-envs",
        "1",
        "--warmup-steps",
        "10",
        "--updates-per-vector-step",
        "2",
        "--sac.hidden",
        "16",
        "16",
        "--no-eval-at-start",
        "--eval-every",
        "1000000",
        "--run-dir",
        str(tmp_path / name),
        "--log-every",
        "40",
        "--no-progress",
        "--device",
        "cpu",
    ]
    if cfg.mode == "pss":
        args += ["--basis-file", str(basis)]
    assert main(args) == 0
    rec = json.loads((tmp_path / name / "config.json").read_text())
    assert rec["train"]["bound"] == cfg.bound and rec["train"]["sac"]["gamma"] == cfg.sac.gamma
    assert not (tmp_path / name / "evals.csv").exists()  # no evaluation was due
    # but the segment is checkpointed: the run is final and its last actor can be evaluated
    from pss.learning.learner import load_run_checkpoint

    st = load_run_checkpoint(tmp_path / name / "checkpoints" / "latest.pt")
    assert st["counters"]["env_steps"] == 120 and st["sac"]["updates"] == 2 * (30 - 10)
    lines = [json.loads(x) for x in open(tmp_path / name / "metrics.jsonl")]
    trains = [x for x in lines if x["event"] == "train"]
    assert trains and trains[-1]["train/updates"] == 2 * (30 - 10)  # 120 steps = 30 queries


@pytest.mark.parametrize("name", [n for n in PRESETS if "fetch" in n])
def test_fetch_presets_run_on_the_builtin_bases(name, tmp_path):
    args = [
        "train",
        name,
        "--total-env-steps",
        "200",
        "--n-envs",
        "2",
        "--warmup-steps",
        "10",
        "--sac.hidden",
        "16",
        "16",
        "--eval-episodes",
        "2",
        "--eval-every",
        "1000000",
        "--probe-n",
        "8",
        "--run-dir",
        str(tmp_path / name),
        "--no-progress",
        "--device",
        "cpu",
    ]
    if "camera" in name:  # pixel SAC: small frames and batches keep it seconds long
        args += ["--image-size", "16", "--sac.batch-size", "32"]
    assert main(args) == 0
    rows = list(csv.DictReader(open(tmp_path / name / "evals.csv")))
    assert len(rows) == 1 and rows[0]["env_steps"] == "0"


@pytest.mark.parametrize("name", list(PRESETS))
def test_every_preset_trains_with_dsrls_episode_rule_and_needs_it(name):
    """SPEC section 4: with episodes ending on success and a -1 per-step reward, alpha * entropy
    above the per-query penalty makes the actor avoid success. Every preset trains with DSRL's
    rule (no end on success), and would have that incentive without it: the guard fires."""
    from pss.learning.rewards import survival_warning

    cfg = preset(name)
    assert cfg.end_on_success is False
    assert survival_warning(cfg, 4, 1.0, 100.0) is None  # no incentive whatever the entropy
    flipped = dataclasses.replace(cfg, end_on_success=True)
    assert _initial_survival_margin(flipped) < 0, name
    h0 = SAC(
        ObservationSpec.state(4),
        cfg.k if cfg.mode == "pss" else 28,
        cfg.bound,
        dataclasses.replace(cfg.sac, hidden=(16,)),
    ).entropy_estimate(torch.zeros(256, 4))
    assert "survival bonus" in survival_warning(flipped, 4, cfg.sac.init_temperature, h0)


def _initial_survival_margin(cfg) -> float:
    """The margin at the untrained actor (H = 4 for every task's base)."""
    d = 8 if cfg.mode == "pss" else 28
    sac = SAC(
        ObservationSpec.state(4),
        cfg.k if cfg.mode == "pss" else d,
        cfg.bound,
        dataclasses.replace(cfg.sac, hidden=(16,)),
    )
    h0 = sac.entropy_estimate(torch.zeros(256, 4))
    return survival_margin(cfg, 4, cfg.sac.init_temperature, h0)


def test_survival_guard_flags_the_recipe_that_ends_on_success():
    """The SPEC recipe with episodes ending on success (docs/demo_study.md: 0.46 -> 0.02) has
    alpha0 * H0 ~ 5.4 nats (k = 8, unit box) against a penalty of 4: the guard must catch it."""
    cfg = dataclasses.replace(preset("diffusion-fetch-pick-place-pss"), end_on_success=True)
    assert _initial_survival_margin(cfg) < 0


def test_demo_smoke_prints_before_after_table(tmp_path, capsys):
    import json

    rc = main(
        [
            "demo",
            "--budget",
            "300",
            "--eval-episodes",
            "4",
            "--run-dir",
            str(tmp_path / "demo"),
            "--no-progress",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "frozen base (prior noise)" in out and "95% Wilson CI" in out
    # 300 env steps end inside the 300-vector-step warm-up: the row names an untrained actor,
    # never "SAC + PSS"
    assert "untrained actor (0 SAC updates)" in out and "SAC + PSS" not in out
    summary = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert summary["sac_updates"] == 0
    assert summary["before"]["episodes"] == 4 and summary["after"]["episodes"] == 4
    for fig in ("spectrum.png", "curve.png"):
        assert (tmp_path / "demo" / fig).exists()


@pytest.mark.parametrize("rule", [False, True])
def test_dsrls_time_limit_rule_stores_the_time_limit_as_a_terminal(rule, tmp_path):
    """Training episodes on Fetch never end on success (DSRL's rule), so every episode ends at its
    50-step limit, inside its 13th chunk of 4. By default that is a truncation (bootstrapped,
    done = 0); with time_limit_terminal (DSRL's chunk wrapper + SB3) it is stored as done = 1."""
    from pss.learning.learner import load_run_checkpoint
    from pss.rl.replay import ReplayBuffer

    cfg = tiny_fetch(
        tmp_path / "r",
        n_envs=1,
        total_env_steps=150,
        eval_at_start=False,
        eval_every=10**6,
        time_limit_terminal=rule,
    )
    run = train(cfg)
    st = load_run_checkpoint(run / "checkpoints" / "latest.pt")
    rb = ReplayBuffer(5000, ObservationSpec.state(28), 8)
    rb.load(run / "checkpoints" / st["replay_file"])
    done = rb.done[: len(rb)].tolist()
    ends = [12, 25, 38]  # the 13th chunk of each 50-step episode (12 x 4 + 2 steps)
    assert len(done) == 39
    assert [i for i, d in enumerate(done) if d] == (ends if rule else [])


def test_the_time_limit_rule_adds_time_limits_to_real_terminations_and_keeps_them(tmp_path):
    """Episodes that end on success terminate for real (done = 1 under either rule); the time
    limit rule adds exactly the episodes that ran out of time. Acting is the same under both
    (prior noise throughout), so the two replays differ only in those flags."""
    from pss.learning.learner import load_run_checkpoint
    from pss.rl.replay import ReplayBuffer

    def done_flags(rule):
        cfg = tiny_fetch(
            tmp_path / f"r{rule}",
            n_envs=1,
            total_env_steps=400,
            eval_at_start=False,
            eval_every=10**6,
            warmup_steps=10**6,  # prior noise only: the same episodes under both rules
            end_on_success=True,
            time_limit_terminal=rule,
        )
        run = train(cfg)
        st = load_run_checkpoint(run / "checkpoints" / "latest.pt")
        rb = ReplayBuffer(5000, ObservationSpec.state(28), 8)
        rb.load(run / "checkpoints" / st["replay_file"])
        return rb.done[: len(rb)].numpy(), rb.reward[: len(rb)].numpy()

    plain, r_plain = done_flags(False)
    dsrl, r_dsrl = done_flags(True)
    np.testing.assert_array_equal(r_plain, r_dsrl)  # the same transitions
    successes = np.flatnonzero(plain)
    assert len(successes) >= 1 and set(successes) <= set(np.flatnonzero(dsrl))
    assert all(r_plain[i] > -4.0 for i in successes)  # a success: its reward counts the +1s
    extra = np.setdiff1d(np.flatnonzero(dsrl), successes)
    assert len(extra) >= 1 and all(r_dsrl[i] <= -1.0 for i in extra)  # time limits, added
