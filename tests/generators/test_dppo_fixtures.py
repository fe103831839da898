"""DPPO compatibility: checkpoints written by DPPO's own code load strictly and reproduce its decodes."""

import numpy as np
import pytest
import torch

from pss.generators import CheckpointError, load_dppo_checkpoint, load_generator
from pss.generators.checkpoint import strip_prefix
from pss.generators.diffusion import alphas_cumprod, cosine_beta_schedule, ddim_timesteps

TASKS = ["lift", "square"]


@pytest.mark.parametrize("task", TASKS)
def test_reference_decode_within_1e5(dppo_fixtures, task):
    gen = load_generator(dppo_fixtures / f"{task}_state_5000.pt")
    ref = np.load(dppo_fixtures / f"{task}_reference.npz")
    out = gen.decode(ref["obs"], ref["noise"].reshape(len(ref["obs"]), -1)).numpy()
    assert out.shape == ref["chunk"].shape
    assert np.abs(out - ref["chunk"]).max() < 1e-5


@pytest.mark.parametrize("task", TASKS)
def test_schedule_and_first_step_match_dppo(dppo_fixtures, task):
    gen = load_generator(dppo_fixtures / f"{task}_state_5000.pt")
    ref = np.load(dppo_fixtures / f"{task}_reference.npz")
    T = len(ref["betas"])
    assert gen.config.sampler.denoising_steps == T
    np.testing.assert_allclose(cosine_beta_schedule(T).numpy(), ref["betas"], atol=1e-7)
    np.testing.assert_allclose(alphas_cumprod(T).numpy(), ref["alphas_cumprod"], atol=1e-6)
    np.testing.assert_array_equal(ddim_timesteps(T, 8).numpy(), ref["ddim_t"])
    eps = gen.first_step_eps(torch.tensor(ref["obs"]), torch.tensor(ref["noise"])).numpy()
    assert np.abs(eps - ref["eps_first_step"]).max() < 1e-5


def test_ema_is_preferred_over_model(dppo_fixtures):
    ref = np.load(dppo_fixtures / "lift_reference.npz")
    obs, w = ref["obs"], ref["noise"].reshape(16, -1)
    ema = load_dppo_checkpoint(dppo_fixtures / "lift_state_5000.pt")
    model = load_dppo_checkpoint(dppo_fixtures / "lift_state_5000.pt", use_ema=False)
    assert ema.metadata["weights"] == "ema" and model.metadata["weights"] == "model"
    assert np.abs(model.decode(obs, w).numpy() - ref["chunk"]).max() > 1e-3


def test_state_dict_names_are_dppo(dppo_fixtures):
    ck = torch.load(dppo_fixtures / "square_state_5000.pt", map_location="cpu", weights_only=True)
    gen = load_generator(dppo_fixtures / "square_state_5000.pt")
    assert set(gen.network.state_dict()) == set(strip_prefix(ck["ema"]))
    assert gen.config.backbone.cond_mlp_dims == (512, 64)
    assert gen.config.backbone.time_dim == 32 and gen.config.backbone.mlp_dims == (1024,) * 3


def test_normalization_file_is_read(dppo_fixtures):
    gen = load_dppo_checkpoint(
        dppo_fixtures / "lift_state_5000.pt", normalization=dppo_fixtures / "lift_normalization.npz"
    )
    assert gen.normalization is not None and gen.normalization.obs_dim == 19
    # a statistics file of the wrong width is refused
    with pytest.raises(CheckpointError, match="obs_dim"):
        load_dppo_checkpoint(
            dppo_fixtures / "square_state_5000.pt",
            normalization=dppo_fixtures / "lift_normalization.npz",
        )


def test_mismatch_lists_missing_and_unexpected_keys(dppo_fixtures, tmp_path):
    from pss.generators import GeneratorConfig, make_generator

    ck = torch.load(dppo_fixtures / "lift_state_5000.pt", map_location="cpu", weights_only=True)
    sd = strip_prefix(ck["ema"])
    sd["extra.weight"] = torch.zeros(1)
    del sd["time_embedding.1.bias"]
    with pytest.raises(CheckpointError) as e:
        make_generator(GeneratorConfig(), sd)
    msg = str(e.value)
    assert (
        "missing keys ['time_embedding.1.bias']" in msg
        and "unexpected keys ['extra.weight']" in msg
    )
