"""Observation maps: how PSS's features become a foreign policy server's request, and how its
reply becomes the chunk PSS steers (docs/remote-policies.md, "Observation maps").

An openpi server for pi0 / pi0.5 takes its own dict layout (LIBERO: ``observation/image``,
``observation/wrist_image``, ``observation/state``, ``prompt``; ALOHA: ``state``,
``images: {cam_high, ...}`` in CHW, ``prompt``), announces ``{}`` as metadata, and answers
``actions [action_horizon, 32]`` of which a robot uses the first 7 or 14. A map is a small JSON
(or TOML) file that states all of it:

.. code-block:: json

    {
      "name": "openpi-libero",
      "request": {
        "observation/image": {"from": "image.agentview", "shape": [256, 256, 3],
                              "resize": [224, 224]},
        "observation/state": {"from": "state", "shape": [8]},
        "prompt": {"value": "pick up the black bowl"}
      },
      "noise": {"shape": [50, 32]},
      "actions": {"horizon": 50, "width": 32, "use": [0, 7]}
    }

- ``request`` mirrors the request dict: a rule (an object with ``from`` or ``value``) is one key;
  any other object is a nested group (ALOHA's ``images/cam_high``), so a key that itself holds a
  slash (LIBERO's ``observation/image``) stays one key. ``from`` names a PSS feature with its
  ``shape`` (``[n]`` for a vector, ``[H, W, 3]`` uint8 for a camera); ``resize`` ([h, w]; openpi's
  resize-with-pad, or ``"resize_mode": "stretch"``), ``layout`` (``HWC`` or ``CHW``) and ``dtype``
  say what the server receives; ``rotate: 180`` turns a frame first (openpi's LIBERO example). ``value`` is a constant (the prompt, which must be a string).
- ``noise``: its ``shape`` as the server's policy takes it (pi0: ``[action_horizon, 32]``), the
  request ``key`` it travels under (``noise``, DSRL's patch) and ``batch``, how many noises one
  request may carry for one observation (1 for a stock server). The steering latent is the noise
  flattened in row-major (C) order: ``w[t * width + j] = noise[t, j]``, D = the product.
- ``actions``: the reply's ``key``, the server's chunk (``horizon`` x ``width``), the columns the
  robot uses (``use: [start, stop]``; pi0 pads to 32) and ``steps``, how many of the chunk's
  actions PSS keeps (default all).
- ``normalized`` (default false): whether the server expects PSS's normalized state and returns
  normalized actions (a ``pss serve`` base) or, like openpi, normalizes inside its policy and so
  takes the robot's raw values.

Numpy and Pillow only (Pillow comes with matplotlib), so a robot computer reads maps without
torch.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pss.errors import PSSError
from pss.observation import Feature, ObservationSpec

LAYOUTS = ("HWC", "CHW")
RESIZE_MODES = ("pad", "stretch")
WIRE_DTYPES = ("uint8", "float32", "float64", "int32", "int64")
_RULE_FIELDS = {"from", "shape", "rotate", "resize", "resize_mode", "layout", "dtype", "value"}
SHIPPED = Path(__file__).resolve().parent.parent / "assets" / "obs_maps"
"""The maps PSS ships (``openpi-libero``, ``openpi-aloha``, ...), found by name."""


class ObservationMapError(PSSError):
    """A map that cannot be read, or an observation it cannot map (one line, naming the field)."""


@dataclass(frozen=True)
class Rule:
    """One key of the server's request: a PSS feature (``source``) or a constant (``value``)."""

    path: tuple[str, ...]
    """The key's place in the request (``("images", "cam_high")``)."""
    source: str | None = None
    shape: tuple[int, ...] = ()
    """The PSS feature's shape (without the batch axis)."""
    resize: tuple[int, int] | None = None
    resize_mode: str = "pad"
    layout: str = "HWC"
    dtype: str = "float32"
    value: Any = None
    rotate: int = 0
    """Degrees the frame is turned before resizing (0 or 180: openpi's LIBERO example turns
    robosuite's frames upside up, as its training data were)."""

    @property
    def name(self) -> str:
        return "/".join(self.path)

    @property
    def is_image(self) -> bool:
        return self.source is not None and len(self.shape) == 3

    def wire_shape(self) -> tuple[int, ...]:
        """The shape the server receives."""
        if not self.is_image:
            return self.shape
        h, w = self.resize or self.shape[:2]
        return (3, h, w) if self.layout == "CHW" else (h, w, 3)

    def convert(self, x: np.ndarray) -> np.ndarray:
        """One row of the source feature (``shape``) as the server takes it."""
        if self.is_image:
            if self.rotate == 180:
                x = x[::-1, ::-1]
            if self.resize is not None and tuple(self.resize) != tuple(x.shape[:2]):
                x = resize_image(x, self.resize, self.resize_mode)
            if self.layout == "CHW":
                x = np.transpose(x, (2, 0, 1))
        return np.ascontiguousarray(x, dtype=self.dtype)


def resize_image(img: np.ndarray, size: tuple[int, int], mode: str = "pad") -> np.ndarray:
    """``img [H, W, 3] uint8`` resized to ``size = (h, w)`` with Pillow's bilinear filter:
    ``pad`` keeps the aspect ratio and pads with black (openpi-client's ``resize_with_pad``),
    ``stretch`` does not."""
    from PIL import Image

    h, w = int(size[0]), int(size[1])
    src = Image.fromarray(np.ascontiguousarray(img, np.uint8))
    if mode == "stretch":
        return np.asarray(src.resize((w, h), Image.BILINEAR))
    ratio = max(img.shape[1] / w, img.shape[0] / h)
    rh, rw = int(img.shape[0] / ratio), int(img.shape[1] / ratio)
    inner = np.asarray(src.resize((rw, rh), Image.BILINEAR))
    out = np.zeros((h, w, 3), np.uint8)
    top, left = (h - rh) // 2, (w - rw) // 2
    out[top : top + rh, left : left + rw] = inner
    return out


def _ints(v: Any, n: int | None, where: str, low: int = 1) -> tuple[int, ...]:
    ok = isinstance(v, (list, tuple)) and (n is None or len(v) == n) and len(v) > 0
    ok = ok and all(isinstance(d, int) and not isinstance(d, bool) and d >= low for d in v)
    if not ok:
        size = f"{n} " if n is not None else ""
        raise ObservationMapError(
            f"field '{where}' must be a list of {size}integers >= {low}, got {v!r}"
        )
    return tuple(int(d) for d in v)


def _rule(path: tuple[str, ...], spec: dict, where: str) -> Rule:
    unknown = sorted(set(spec) - _RULE_FIELDS)
    if unknown:
        raise ObservationMapError(
            f"field '{where}' has unknown entries {unknown}; a rule takes "
            f"{', '.join(sorted(_RULE_FIELDS))}"
        )
    if ("from" in spec) == ("value" in spec):
        raise ObservationMapError(
            f"field '{where}' must give exactly one of 'from' (a PSS feature) or 'value' (a constant)"
        )
    if "value" in spec:
        value = spec["value"]
        if path[-1] == "prompt" and not isinstance(value, str):
            raise ObservationMapError(
                f"field '{where}.value' (the prompt) must be a string, got {type(value).__name__}"
            )
        if not isinstance(value, (str, int, float, bool, list)):
            raise ObservationMapError(
                f"field '{where}.value' must be a string, number, boolean or list, got "
                f"{type(value).__name__}"
            )
        return Rule(path, value=value)
    source = spec["from"]
    if not isinstance(source, str) or not source:
        raise ObservationMapError(f"field '{where}.from' must be a feature name, got {source!r}")
    shape = _ints(spec.get("shape"), None, f"{where}.shape")
    image = source.startswith("image.")
    if image and (len(shape) != 3 or shape[2] != 3):
        raise ObservationMapError(
            f"field '{where}.shape' of camera {source} must be [H, W, 3], got {list(shape)}"
        )
    if not image and len(shape) != 1:
        raise ObservationMapError(
            f"field '{where}.shape' of vector {source} must be [n], got {list(shape)}"
        )
    layout, mode = spec.get("layout", "HWC"), spec.get("resize_mode", "pad")
    dtype = spec.get("dtype", "uint8" if image else "float32")
    for key, v, allowed in (
        ("layout", layout, LAYOUTS),
        ("resize_mode", mode, RESIZE_MODES),
        ("dtype", dtype, WIRE_DTYPES),
    ):
        if v not in allowed:
            raise ObservationMapError(
                f"field '{where}.{key}' must be one of {', '.join(allowed)}, got {v!r}"
            )
    if not image and ("resize" in spec or "layout" in spec):
        raise ObservationMapError(
            f"field '{where}': 'resize' and 'layout' apply to cameras (image.<name>) only"
        )
    resize = _ints(spec["resize"], 2, f"{where}.resize") if "resize" in spec else None
    rotate = spec.get("rotate", 0)
    if rotate not in (0, 180) or (rotate and not image):
        raise ObservationMapError(
            f"field '{where}.rotate' must be 0 or 180 (cameras only), got {rotate!r}"
        )
    return Rule(path, source, shape, resize, mode, layout, dtype, rotate=rotate)  # type: ignore[arg-type]


def _rules(tree: Any, path: tuple[str, ...], where: str) -> list[Rule]:
    if not isinstance(tree, dict) or not tree:
        raise ObservationMapError(f"field '{where}' must be a non-empty object of request keys")
    out: list[Rule] = []
    for key, sub in tree.items():
        if not isinstance(sub, dict):
            raise ObservationMapError(
                f'field \'{where}.{key}\' must be a rule ({{"from": ...}} or {{"value": ...}}) '
                f"or a nested group, got {type(sub).__name__}"
            )
        here = (*path, str(key))
        sub_where = f"{where}.{key}"
        if "from" in sub or "value" in sub:
            out.append(_rule(here, sub, sub_where))
        else:
            out.extend(_rules(sub, here, sub_where))
    return out


@dataclass(frozen=True)
class ObservationMap:
    """A parsed map (see the module docstring for the file's fields)."""

    name: str
    rules: tuple[Rule, ...]
    noise_shape: tuple[int, ...] | None = None
    noise_key: str = "noise"
    noise_batch: int = 1
    actions_key: str = "actions"
    action_horizon: int | None = None
    action_width: int | None = None
    use: tuple[int, int] | None = None
    steps: int | None = None
    normalized: bool = False
    digest: str = ""
    source_file: str = ""

    @classmethod
    def from_dict(cls, raw: Any, source: str = "the observation map") -> ObservationMap:
        if not isinstance(raw, dict):
            raise ObservationMapError(f"{source} must be an object, got {type(raw).__name__}")
        known = {"name", "description", "request", "noise", "actions", "normalized"}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ObservationMapError(
                f"{source} has unknown fields {unknown}; a map takes {', '.join(sorted(known))}"
            )
        rules = tuple(_rules(raw.get("request"), (), "request"))
        sources = [r.source for r in rules if r.source is not None]
        if not sources:
            raise ObservationMapError("field 'request' must map at least one PSS feature ('from')")
        shapes: dict[str, tuple[int, ...]] = {}
        for r in rules:  # one PSS feature may feed two keys, at one shape
            if r.source is not None and shapes.setdefault(r.source, r.shape) != r.shape:
                raise ObservationMapError(
                    f"field 'request.{'.'.join(r.path)}.shape': feature {r.source} is "
                    f"{list(shapes[r.source])} elsewhere in the map, {list(r.shape)} here"
                )
        noise = raw.get("noise", {})
        actions = raw.get("actions", {})
        for sec, v, keys in (
            ("noise", noise, {"shape", "key", "batch"}),
            ("actions", actions, {"key", "horizon", "width", "use", "steps"}),
        ):
            if not isinstance(v, dict) or set(v) - keys:
                raise ObservationMapError(
                    f"field '{sec}' must be an object of {', '.join(sorted(keys))}, got {v!r}"
                )
        shape = _ints(noise["shape"], None, "noise.shape") if "shape" in noise else None
        use = _ints(actions["use"], 2, "actions.use", low=0) if "use" in actions else None
        if use is not None and use[1] <= use[0]:
            raise ObservationMapError(
                f"field 'actions.use' must be [start, stop] with stop > start, got {list(use)}"
            )

        def one(sec: dict, key: str, where: str) -> int | None:
            if key not in sec:
                return None
            v = sec[key]
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ObservationMapError(f"field '{where}' must be an integer >= 1, got {v!r}")
            return int(v)

        keys = {}
        for where, sec, key in (("noise.key", noise, "key"), ("actions.key", actions, "key")):
            v = sec.get(key, where.split(".")[0])
            if not isinstance(v, str) or not v:
                raise ObservationMapError(f"field '{where}' must be a key name, got {v!r}")
            keys[where] = v
        normalized = raw.get("normalized", False)
        if not isinstance(normalized, bool):
            raise ObservationMapError(
                f"field 'normalized' must be true or false, got {normalized!r}"
            )
        name = raw.get("name", "")
        if not isinstance(name, str):
            raise ObservationMapError(f"field 'name' must be a string, got {name!r}")
        m = cls(
            name=name,
            rules=rules,
            noise_shape=shape,
            noise_key=keys["noise.key"],
            noise_batch=one(noise, "batch", "noise.batch") or 1,
            actions_key=keys["actions.key"],
            action_horizon=one(actions, "horizon", "actions.horizon"),
            action_width=one(actions, "width", "actions.width"),
            use=use,  # type: ignore[arg-type]
            steps=one(actions, "steps", "actions.steps"),
            normalized=normalized,
            # what the server receives and returns decides the digest; the description does not
            digest=hashlib.sha256(
                json.dumps(
                    {k: v for k, v in raw.items() if k != "description"}, sort_keys=True
                ).encode()
            ).hexdigest()[:16],
        )
        if m.action_width is not None and m.use is not None and m.use[1] > m.action_width:
            raise ObservationMapError(
                f"field 'actions.use' {list(m.use)} reaches past the server's action width "
                f"{m.action_width}"
            )
        if m.steps is not None and m.action_horizon is not None and m.steps > m.action_horizon:
            raise ObservationMapError(
                f"field 'actions.steps' ({m.steps}) exceeds the server's chunk of "
                f"{m.action_horizon} actions"
            )
        return m

    @classmethod
    def load(cls, path_or_name: str | Path) -> ObservationMap:
        """A map file (``.json`` or ``.toml``), or the name of a shipped map (``openpi-libero``)."""
        p = Path(path_or_name)
        if not p.exists() and (SHIPPED / f"{path_or_name}.json").exists():
            p = SHIPPED / f"{path_or_name}.json"
        if not p.is_file():
            shipped = ", ".join(sorted(f.stem for f in SHIPPED.glob("*.json")))
            raise ObservationMapError(
                f"field 'obs_map': no map file {str(path_or_name)!r} (a .json or .toml file, or "
                f"a shipped map: {shipped})"
            )
        try:
            if p.suffix == ".toml":
                import tomllib

                raw = tomllib.loads(p.read_text())
            else:
                raw = json.loads(p.read_text())
        except (ValueError, UnicodeDecodeError) as e:
            raise ObservationMapError(
                f"field 'obs_map': {p} is not valid {p.suffix[1:] or 'JSON'} ({e})"
            ) from None
        try:
            m = cls.from_dict(raw, f"observation map {p}")
        except ObservationMapError as e:
            raise ObservationMapError(f"observation map {p}: {e}") from None
        # a shipped map by its name; a user's file by its absolute path (a deploy may run elsewhere)
        shipped = p.parent == SHIPPED and p.stem == str(path_or_name)
        return dataclasses.replace(
            m, source_file=str(path_or_name) if shipped else str(p.resolve())
        )

    # --- what PSS sees -------------------------------------------------------------------
    @property
    def observation_spec(self) -> ObservationSpec:
        """The PSS features the map reads, vectors first in map order, then the cameras."""
        seen: dict[str, Feature] = {}
        for r in self.rules:
            if r.source is not None and r.source not in seen:
                seen[r.source] = (
                    Feature(r.shape, "uint8", "image") if r.is_image else Feature(r.shape)
                )
        vectors = {n: f for n, f in seen.items() if f.kind == "vector"}
        images = {n: f for n, f in seen.items() if f.kind == "image"}
        return ObservationSpec({**vectors, **images})

    def to_json(self) -> dict[str, Any]:
        """What ``config.json`` records of the map (its name, file and digest)."""
        return {"name": self.name, "file": self.source_file, "digest": self.digest}

    # --- requests and replies ------------------------------------------------------------
    def request(self, obs: dict[str, np.ndarray], noise: np.ndarray | None) -> dict[str, Any]:
        """The server's request for one observation (``{feature: [*shape]}``) and its noise
        (``[*noise_shape]``, or ``[n, *noise_shape]`` for a batch of noises; None: none sent)."""
        out: dict[str, Any] = {}
        for r in self.rules:
            if r.source is None:
                v: Any = r.value
            else:
                if r.source not in obs:
                    raise ObservationMapError(
                        f"field 'request.{'.'.join(r.path)}.from': the observation has no "
                        f"feature {r.source!r} (it has {', '.join(sorted(obs)) or 'none'})"
                    )
                x = np.asarray(obs[r.source])
                want_dtype = np.uint8 if r.is_image else None
                if tuple(x.shape) != r.shape or (want_dtype and x.dtype != want_dtype):
                    kind = "uint8 " if r.is_image else ""
                    raise ObservationMapError(
                        f"feature {r.source!r} must be {kind}of shape {list(r.shape)} for "
                        f"'{r.name}', got {x.dtype} {list(x.shape)}"
                    )
                if not r.is_image and not np.isfinite(x).all():
                    raise ObservationMapError(f"feature {r.source!r} holds NaN or inf")
                v = r.convert(x)
            node = out
            for key in r.path[:-1]:
                node = node.setdefault(key, {})
            node[r.path[-1]] = v
        if noise is not None:
            w = np.ascontiguousarray(noise, np.float32)
            shape = self.noise_shape
            if shape is not None and (
                tuple(w.shape[-len(shape) :]) != shape or w.ndim > len(shape) + 1
            ):
                raise ObservationMapError(
                    f"noise of shape {list(w.shape)} does not fit the map's field 'noise.shape' "
                    f"{list(shape or ())} (one noise, or [N, ...] for N of one observation)"
                )
            out[self.noise_key] = w
        return out

    def chunk(self, actions: Any, batch: int | None, url: str) -> np.ndarray:
        """``[steps, use]`` (or ``[batch, steps, use]``) of a reply's actions, checked against
        the server's chunk ``[horizon, width]``."""
        a = np.asarray(actions, np.float32)
        lead = () if batch is None else (batch,)
        ok = a.ndim == len(lead) + 2 and tuple(a.shape[: len(lead)]) == lead
        h, w = (a.shape[-2], a.shape[-1]) if ok else (None, None)
        ok = ok and (self.action_horizon is None or h == self.action_horizon)
        ok = ok and (self.action_width is None or w == self.action_width)
        stop = self.use[1] if self.use else 0
        ok = ok and (w or 0) >= stop and (h or 0) >= (self.steps or 0)
        if not ok:
            want = (
                "["
                + ", ".join(
                    [
                        *(str(b) for b in lead),
                        str(self.action_horizon or "H"),
                        str(self.action_width or "A"),
                    ]
                )
                + "]"
            )
            raise ObservationMapError(
                f"policy server at {url} sent '{self.actions_key}' of shape {list(a.shape)}; the "
                f"observation map expects {want}"
            )
        a = a[..., : self.steps or a.shape[-2], :]
        return a[..., self.use[0] : self.use[1]] if self.use else a
