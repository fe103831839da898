"""`pss eval` on frozen bases: the built-in Fetch bases, bad inputs."""

import json

import pytest

from pss.cli import main
from pss.generators.zoo import bases_dir

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


@pytest.mark.parametrize("family", ["diffusion", "flow"])
def test_builtin_base_evaluates_with_only_the_task(family, capsys):
    if not (bases_dir() / f"fetch-pick-place_{family}.pt").exists():
        pytest.fail("the built-in Fetch base is missing from the package (run `make bases`)")
    args = [
        "eval",
        "--task",
        "fetch-pick-place",
        "--episodes",
        "4",
        "--n-envs",
        "2",
        "--json",
        "--no-progress",
    ]
    if family == "flow":
        args += ["--family", "flow"]
    assert main(args + ["--seed", "3"]) == 0
    res = json.loads(capsys.readouterr().out)
    # the command evaluates the shipped base of that family with its prior noise: the same
    # numbers as evaluate() on that checkpoint with the same seeds
    from pss.experiments.evaluate import evaluate, generator_policy
    from pss.generators import load_generator
    from pss.generators.checkpoint import file_hash

    ck = bases_dir() / f"fetch-pick-place_{family}.pt"
    gen = load_generator(ck)
    ref = evaluate(
        "fetch-pick-place", generator_policy(gen, 3), 4, gen.normalization, 4, 2, 3, progress=False
    )
    for key in ("successes", "env_steps", "mean_length", "ci_low", "ci_high"):
        assert res[key] == getattr(ref, key), key
    assert res["family"] == family and res["checkpoint_hash"] == file_hash(ck)


def test_checkpoint_for_another_task_is_refused(capsys):
    ck = bases_dir() / "fetch-pick-place_diffusion.pt"
    assert main(["eval", "--checkpoint", str(ck), "--task", "fetch-push", "--episodes", "2"]) == 2
    assert "trained for task 'fetch-pick-place', not 'fetch-push'" in capsys.readouterr().err
    assert (
        main(["eval", "--checkpoint", str(ck), "--task", "robomimic-lift", "--episodes", "2"]) == 2
    )
    assert main(["eval", "--task", "nope"]) == 2
    assert "unknown task 'nope'" in capsys.readouterr().err


def test_dppo_checkpoint_evaluates_on_robomimic_lift(dppo_fixtures, capsys):
    pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
    args = [
        "eval",
        "--checkpoint",
        str(dppo_fixtures / "lift_state_5000.pt"),
        "--task",
        "lift",
        "--normalization",
        str(dppo_fixtures / "lift_normalization.npz"),
        "--episodes",
        "1",
        "--n-envs",
        "1",
        "--json",
        "--no-progress",
    ]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["task"] == "robomimic-lift" and res["env_steps"] >= 4  # at least one chunk
    from pss.generators.checkpoint import file_hash

    assert res["checkpoint_hash"] == file_hash(dppo_fixtures / "lift_state_5000.pt")
    assert res["family"] == "diffusion"


@pytest.mark.parametrize("task", ["lift", "can", "square"])
def test_shipped_robomimic_bases_load_by_task_alone_and_evaluate(task, capsys):
    """`pss eval --task can` works on a fresh clone: the Lift, Can and Square bases ship in the package."""
    pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
    from pss.generators.bases import load_frozen_base
    from pss.tasks import task_spec

    spec = task_spec(task)
    for family in ("diffusion", "flow"):
        gen, ck, name = load_frozen_base(task, family=family)
        assert ck.parent == bases_dir() and name == spec.name
        assert gen.metadata["task"] == spec.name and gen.family == family
        assert (gen.obs_dim, gen.action_dim) == (spec.obs_dim, spec.action_dim)
    args = ["eval", "--task", task, "--episodes", "1", "--n-envs", "1", "--json", "--no-progress"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["task"] == spec.name and res["episodes"] == 1 and res["env_steps"] > 0
