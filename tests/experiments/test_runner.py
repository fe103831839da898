"""Training runs: a killed-and-resumed run reproduces the uninterrupted one; every preset runs."""

import csv
import dataclasses

import numpy as np
import pytest
import torch

from pss.cli import main
from pss.data.normalization import Normalization
from pss.envs import task_spec
from pss.experiments.presets import PRESETS, preset
from pss.experiments.runner import survival_margin, train
from pss.generators import BackboneConfig, GeneratorConfig, make_generator, save_generator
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
        utd=0.5,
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
    sa = torch.load(full / "checkpoints" / "latest.pt", weights_only=False)["sac"]["actor"]
    sb = torch.load(part / "checkpoints" / "latest.pt", weights_only=False)["sac"]["actor"]
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], atol=0, rtol=0)


def test_run_folder_layout_and_eval_run(tmp_path, capsys):
    out = train(tiny_fetch(tmp_path / "r", total_env_steps=160))
    for name in (
        "config.json",
        "metrics.jsonl",
        "evals.csv",
        "basis.npz",
        "spectrum.json",
        "spectrum.png",
        "curve.png",
        "checkpoints/latest.pt",
        "checkpoints/replay.npz",
        "checkpoints/best_actor.pt",
    ):
        assert (out / name).exists(), name
    assert (out / "tb").is_dir()
    assert list(csv.DictReader(open(out / "evals.csv")))[0].keys() >= {
        "env_steps",
        "success_rate",
        "n_episodes",
        "ci_low",
        "ci_high",
        "wall_s",
    }
    assert (
        main(["eval", str(out), "--episodes", "2", "--n-envs", "2", "--json", "--no-progress"]) == 0
    )
    import json

    res = json.loads(capsys.readouterr().out)
    assert res["episodes"] == 2 and res["mode"] == "pss"


def test_changed_config_refuses_to_resume(tmp_path):
    train(tiny_fetch(tmp_path / "r", total_env_steps=160))
    from pss.errors import PSSError

    with pytest.raises(PSSError, match=r"different \['k'\]"):
        train(tiny_fetch(tmp_path / "r", total_env_steps=160, k=4))


def test_survival_margin_is_logged(tmp_path):
    import json

    out = train(tiny_fetch(tmp_path / "r", total_env_steps=160))
    init = [json.loads(x) for x in open(out / "metrics.jsonl") if '"init"' in x][0]
    # reward -1 per step, H = 4: the per-query penalty is 4; alpha0 * H0 must be compared with it
    assert init["train/survival_margin"] == pytest.approx(
        4 - 1.0 * init["train/initial_entropy"], abs=1e-3
    )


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


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", [n for n in PRESETS if "fetch" not in n and not n.endswith("-cpu")]
)
def test_every_paper_preset_and_its_cpu_variant_run(name, tmp_path):
    pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
    for variant in (name, name + "-cpu"):
        cfg = preset(variant)
        ck, basis = _tiny_checkpoint(tmp_path, cfg.task, cfg.family)
        args = [
            "train",
            variant,
            "--checkpoint",
            str(ck),
            "--total-env-steps",
            "200",
            "--n-envs",
            "1",
            "--warmup-steps",
            "20",
            "--sac.hidden",
            "16",
            "16",
            "--no-eval-at-start",
            "--eval-every",
            "1000000",
            "--run-dir",
            str(tmp_path / variant),
            "--no-progress",
            "--device",
            "cpu",
        ]
        if cfg.mode == "pss":
            args += ["--basis-file", str(basis)]
        assert main(args) == 0, variant
        assert (tmp_path / variant / "config.json").exists()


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
    assert main(args) == 0
    rows = list(csv.DictReader(open(tmp_path / name / "evals.csv")))
    assert len(rows) == 1 and rows[0]["env_steps"] == "0"


@pytest.mark.parametrize("name", list(PRESETS))
def test_presets_have_no_survival_bonus(name):
    """SPEC section 4: with episodes ending on success and a -1 per-step reward, alpha * entropy
    must stay below the per-query penalty early, or the actor learns to avoid success."""
    cfg = preset(name)
    if not cfg.end_on_success or not cfg.sac.backup_entropy:
        return  # success is never cut short, or no entropy enters the target: no incentive
    assert _initial_survival_margin(cfg) > 0, name


def _initial_survival_margin(cfg) -> float:
    """The margin at the untrained actor (H = 4 for every task's base)."""
    d = 8 if cfg.mode == "pss" else 28
    sac = SAC(
        4, cfg.k if cfg.mode == "pss" else d, cfg.bound, dataclasses.replace(cfg.sac, hidden=(16,))
    )
    h0 = sac.entropy_estimate(torch.zeros(256, 4))
    return survival_margin(cfg, 4, cfg.sac.init_temperature, h0)


def test_survival_guard_flags_the_recipe_that_ends_on_success():
    """The SPEC recipe with episodes ending on success (docs/demo_study.md: 0.46 -> 0.02) has
    alpha0 * H0 ~ 8 nats against a penalty of 4: the guard above must catch it."""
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
    assert (
        "frozen base (prior noise)" in out and "SAC + PSS (k=8)" in out and "95% Wilson CI" in out
    )
    summary = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert summary["before"]["episodes"] == 4 and summary["after"]["episodes"] == 4
    for fig in ("spectrum.png", "curve.png"):
        assert (tmp_path / "demo" / fig).exists()
