"""Frozen generators ``f(s, w)``: DPPO-exact DDIM diffusion and Euler flow matching."""

from pss.generators.base import Generator, GeneratorInputError, check_decode_inputs
from pss.generators.checkpoint import (
    CheckpointError,
    load_dppo_checkpoint,
    load_generator,
    make_generator,
    save_generator,
)
from pss.generators.config import (
    ARCHITECTURES,
    BackboneConfig,
    GeneratorConfig,
    SamplerConfig,
    architecture,
)
from pss.generators.diffusion import (
    DiffusionGenerator,
    alphas_cumprod,
    cosine_beta_schedule,
    ddim_timesteps,
)
from pss.generators.flow import FlowGenerator, sample_flow_times
from pss.generators.mlp import DiffusionMLP
from pss.generators.policy import MLPGenerator

__all__ = [
    "ARCHITECTURES",
    "BackboneConfig",
    "CheckpointError",
    "DiffusionGenerator",
    "DiffusionMLP",
    "FlowGenerator",
    "Generator",
    "GeneratorConfig",
    "GeneratorInputError",
    "MLPGenerator",
    "SamplerConfig",
    "alphas_cumprod",
    "architecture",
    "check_decode_inputs",
    "cosine_beta_schedule",
    "ddim_timesteps",
    "load_dppo_checkpoint",
    "load_generator",
    "make_generator",
    "sample_flow_times",
    "save_generator",
]
