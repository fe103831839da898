"""SAC on the frozen base's own image features (``--sac-image-encoder base``, docs/visual.md).

A visual base already holds an image encoder that behaviour cloning trained. Instead of a pixel
SAC that trains its own convolutional encoder on every update (DrQ-v2), SAC can observe the
frozen encoder's features: each frame is encoded once, when it is observed, and the replay
stores the ``features.<camera>`` vector in place of ``image.<camera>``, so the update runs at
the speed of a state SAC. The features are frozen: SAC's loss never moves the base.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from pss.errors import PSSError
from pss.generators.base import Generator, observation_spec_of
from pss.observation import Feature, ObservationSpec

PREFIX = "features."
"""``features.<camera>``: the base's encoding of ``image.<camera>``."""


def feature_of(image_feature: str) -> str:
    """``image.<camera>`` -> ``features.<camera>``."""
    return PREFIX + image_feature.removeprefix("image.")


def with_base_features(spec: ObservationSpec, gen: Generator) -> ObservationSpec:
    """``spec`` with every frame the base reads replaced, in place, by the base's features of
    it (float32 ``[vision.features]``). A base that reads no frame is one line."""
    read = observation_spec_of(gen).image_features
    if not read:
        raise PSSError(
            "field 'sac_image_encoder': 'base' borrows a visual base's image encoder, but this "
            "base reads no camera (use 'sac', SAC's own encoder, or a visual base)"
        )
    vision = getattr(getattr(gen, "config", None), "vision", None)
    if vision is None:  # a served base: its encoder is on the server
        raise PSSError(
            "field 'sac_image_encoder': 'base' needs the visual base's encoder here; a served "
            "base keeps it on its server (use 'sac', or a local --checkpoint)"
        )
    width = vision.features
    return ObservationSpec(
        {
            (feature_of(n) if n in read else n): (Feature((width,)) if n in read else f)
            for n, f in spec.items()
        }
    )


def observes_base_features(spec: ObservationSpec) -> bool:
    """Whether an observer of ``spec`` reads base features (``features.<camera>``)."""
    return any(n.startswith(PREFIX) for n in spec)


def add_base_features(spec: ObservationSpec, gen: Generator, obs: Any) -> Any:
    """``obs`` as an observer of ``spec`` reads it: the base's features of each frame that
    ``spec`` wants as ``features.<camera>`` (computed from ``image.<camera>`` unless present),
    and ``spec``'s other features; an observation without base features passes through."""
    if not observes_base_features(spec) or not isinstance(obs, Mapping):
        return obs
    out = {}
    for name in spec:
        if name in obs:
            out[name] = obs[name]
        elif name.startswith(PREFIX):
            frame = "image." + name.removeprefix(PREFIX)
            if frame not in obs:
                raise PSSError(f"observation lacks '{frame}', whose features SAC observes")
            out[name] = gen.image_features(obs[frame]).cpu().numpy().astype(np.float32)  # type: ignore[attr-defined]
    return out
