"""Small torch helpers shared by the generators and the RL networks."""

from __future__ import annotations

from torch import nn

from pss.errors import ConfigError

_ACTIVATIONS = {
    "ReLU": nn.ReLU,
    "ELU": nn.ELU,
    "GELU": nn.GELU,
    "Tanh": nn.Tanh,
    "Mish": nn.Mish,
    "Identity": nn.Identity,
    "Softplus": nn.Softplus,
}


def activation(name: str) -> nn.Module:
    """An activation module by DPPO's name (``Mish``, ``ReLU``, ``Tanh``, ...)."""
    try:
        return _ACTIVATIONS[name]()
    except KeyError:
        raise ConfigError(f"unknown activation '{name}'; known: {sorted(_ACTIVATIONS)}") from None
