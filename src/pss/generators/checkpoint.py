"""Saving and loading generators: PSS's own checkpoint format and DPPO's.

PSS format (``torch.save`` of a dict)::

    {"format": "pss-generator", "format_version": 1, "family", "config", "ema" (state dict),
     "normalization" (or None), "metadata"}

DPPO format: ``{"epoch", "model", "ema"}`` with keys prefixed ``network.``; the EMA weights are
preferred. The architecture is read off the parameter shapes; the DDPM step count is not in the
file (20 for RoboMimic Lift/Can, 100 for Square) and the statistics come from DPPO's
``normalization.npz`` next to it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import torch

from pss.data.normalization import Normalization
from pss.generators.config import BackboneConfig, GeneratorConfig, SamplerConfig
from pss.generators.diffusion import DiffusionGenerator
from pss.generators.flow import FlowGenerator
from pss.generators.policy import MLPGenerator, build_network
from pss.utils.checkpoint import CheckpointError, atomic_torch_save, safe_torch_load

FORMAT = "pss-generator"
FORMAT_VERSION = 1
_FAMILIES: dict[str, type[MLPGenerator]] = {"diffusion": DiffusionGenerator, "flow": FlowGenerator}


def file_hash(path: str | Path, n: int = 16) -> str:
    """First ``n`` hex digits of the file's SHA-256 (recorded in run configs and spectra)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:n]


def make_generator(
    config: GeneratorConfig,
    state_dict: dict[str, torch.Tensor] | None = None,
    normalization: Normalization | None = None,
    metadata: dict[str, Any] | None = None,
    device: str | torch.device = "cpu",
) -> MLPGenerator:
    """Build the generator of ``config.family``; load ``state_dict`` strictly if given."""
    if config.family not in _FAMILIES:
        raise CheckpointError(
            f"unknown generator family '{config.family}'; known: {sorted(_FAMILIES)}"
        )
    net = build_network(config)
    if state_dict is not None:
        load_strict(net, state_dict)
    return _FAMILIES[config.family](net, config, normalization, metadata, device)


def load_strict(net: torch.nn.Module, state_dict: dict[str, torch.Tensor]) -> None:
    """``load_state_dict(strict=True)`` with a readable list of missing/unexpected/mismatched keys."""
    own = net.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    shapes = [
        f"{k}: checkpoint {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}"
        for k in sorted(set(own) & set(state_dict))
        if tuple(own[k].shape) != tuple(state_dict[k].shape)
    ]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing keys {missing}")
        if unexpected:
            parts.append(f"unexpected keys {unexpected}")
        if shapes:
            parts.append(f"shape mismatches {shapes}")
        raise CheckpointError("checkpoint does not match the architecture: " + "; ".join(parts))
    net.load_state_dict(state_dict, strict=True)


def save_generator(gen: MLPGenerator, path: str | Path, extra_metadata: dict | None = None) -> None:
    """Write ``gen`` in PSS's format, atomically (a kill never leaves a half-written file)."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "family": gen.family,
        "config": gen.config.to_dict(),
        "ema": {k: v.detach().cpu() for k, v in gen.network.state_dict().items()},
        "normalization": gen.normalization.to_dict() if gen.normalization is not None else None,
        "metadata": {**gen.metadata, **(extra_metadata or {})},
    }
    atomic_torch_save(payload, path)


# ---------------------------------------------------------------------------------- DPPO
def strip_prefix(
    state_dict: dict[str, torch.Tensor], prefix: str = "network."
) -> dict[str, torch.Tensor]:
    """Drop DPPO's ``network.`` prefix; keys without it are kept as they are."""
    return {k[len(prefix) :] if k.startswith(prefix) else k: v for k, v in state_dict.items()}


def infer_dppo_backbone(state_dict: dict[str, torch.Tensor], action_dim: int = 7) -> BackboneConfig:
    """Read a ``DiffusionMLP`` shape off its (prefix-stripped) parameters.

    ``action_dim`` splits the output width ``H * A``; it comes from ``normalization.npz``
    (``len(action_min)``) when available, else RoboMimic's 7.
    """
    sd = state_dict
    try:
        time_dim = sd["time_embedding.1.weight"].shape[1]
        residual = "mlp_mean.layers.0.weight" in sd
        if residual:
            n_layers = 1 + max(int(k.split(".")[2]) for k in sd if k.startswith("mlp_mean.layers."))
            first = sd["mlp_mean.layers.0.weight"]
            hidden = first.shape[0]
            n_blocks = n_layers - 2
            mlp_dims = (hidden,) * (1 + 2 * n_blocks)
            out = sd[f"mlp_mean.layers.{n_layers - 1}.weight"].shape[0]
        else:
            idx = sorted({int(k.split(".")[2]) for k in sd if k.startswith("mlp_mean.moduleList.")})
            ws = [sd[f"mlp_mean.moduleList.{i}.linear_1.weight"] for i in idx]
            first = ws[0]
            mlp_dims = tuple(w.shape[0] for w in ws[:-1])
            out = ws[-1].shape[0]
        cond = sorted({int(k.split(".")[2]) for k in sd if k.startswith("cond_mlp.moduleList.")})
        cond_dims = tuple(sd[f"cond_mlp.moduleList.{i}.linear_1.weight"].shape[0] for i in cond)
        if cond_dims:
            obs_dim = sd["cond_mlp.moduleList.0.linear_1.weight"].shape[1]
        else:
            obs_dim = first.shape[1] - out - time_dim
        layernorm = any(".norm" in k for k in sd)
    except (KeyError, ValueError, IndexError) as e:
        raise CheckpointError(f"not a DPPO DiffusionMLP state dict (could not find {e})") from e
    if out % action_dim:
        raise CheckpointError(
            f"DPPO checkpoint output width {out} is not a multiple of action_dim={action_dim}"
        )
    return BackboneConfig(
        obs_dim=int(obs_dim),
        horizon=out // action_dim,
        action_dim=action_dim,
        time_dim=int(time_dim),
        mlp_dims=tuple(int(d) for d in mlp_dims),
        cond_mlp_dims=cond_dims,
        residual=residual,
        use_layernorm=layernorm,
    )


def load_dppo_checkpoint(
    path: str | Path,
    *,
    denoising_steps: int | None = None,
    normalization: str | Path | Normalization | None = None,
    ddim_steps: int = 8,
    use_ema: bool = True,
    device: str | torch.device = "cpu",
) -> DiffusionGenerator:
    """Load a DPPO ``{"epoch", "model", "ema"}`` checkpoint as a DDIM :class:`DiffusionGenerator`.

    ``denoising_steps`` defaults to 100 when the backbone has Square's observation encoder and 20
    otherwise (DPPO's RoboMimic configs); pass it for anything else.
    """
    ck = _torch_load(path)
    key = "ema" if use_ema and "ema" in ck else "model"
    if key not in ck:
        raise CheckpointError(
            f"'{path}': a DPPO checkpoint must hold 'ema' or 'model', found {sorted(ck)}"
        )
    norm = _as_normalization(normalization, path)
    sd = strip_prefix(ck[key])
    backbone = infer_dppo_backbone(sd, action_dim=norm.action_dim if norm else 7)
    if norm is not None and norm.obs_dim != backbone.obs_dim:
        raise CheckpointError(
            f"normalization has obs_dim {norm.obs_dim} but the checkpoint expects {backbone.obs_dim}"
        )
    if denoising_steps is None:
        denoising_steps = 100 if backbone.cond_mlp_dims else 20
    cfg = GeneratorConfig(
        family="diffusion",
        backbone=backbone,
        sampler=SamplerConfig(denoising_steps=denoising_steps, ddim_steps=ddim_steps),
    )
    meta = {
        "source": "dppo",
        "weights": key,
        "epoch": int(ck.get("epoch", -1)),
        "checkpoint_hash": file_hash(path),
    }
    gen = make_generator(cfg, sd, norm, meta, device)
    assert isinstance(gen, DiffusionGenerator)
    return gen


def _as_normalization(
    norm: str | Path | Normalization | None, ck_path: str | Path
) -> Normalization | None:
    if isinstance(norm, Normalization):
        return norm
    if norm is not None:
        return Normalization.load(norm)
    sibling = Path(ck_path).with_name("normalization.npz")
    return Normalization.load(sibling) if sibling.is_file() else None


def _torch_load(path: str | Path) -> dict[str, Any]:
    return safe_torch_load(path, "checkpoint")


# ---------------------------------------------------------------------------------- either
def load_generator(
    path: str | Path,
    device: str | torch.device = "cpu",
    *,
    denoising_steps: int | None = None,
    normalization: str | Path | Normalization | None = None,
) -> MLPGenerator:
    """Load a PSS or DPPO generator checkpoint (the format is detected from the file)."""
    ck = _torch_load(path)
    if ck.get("format") == FORMAT:
        version = ck.get("format_version")
        if version != FORMAT_VERSION:
            raise CheckpointError(
                f"'{path}' has format_version {version}; this PSS reads version {FORMAT_VERSION}"
            )
        cfg = GeneratorConfig.from_dict(ck["config"])
        norm = Normalization.from_dict(ck["normalization"]) if ck.get("normalization") else None
        if normalization is not None:
            norm = _as_normalization(normalization, path)
        meta = dict(ck.get("metadata") or {})
        meta.setdefault("checkpoint_hash", file_hash(path))
        meta["checkpoint_hash"] = file_hash(path)
        return make_generator(cfg, ck["ema"], norm, meta, device)
    if "ema" in ck or "model" in ck:
        return load_dppo_checkpoint(
            path, denoising_steps=denoising_steps, normalization=normalization, device=device
        )
    raise CheckpointError(
        f"'{path}' is neither a PSS generator (format='{FORMAT}') nor a DPPO checkpoint "
        f"(keys 'model'/'ema'); found keys {sorted(ck)[:8]}"
    )
