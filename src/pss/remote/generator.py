"""A served frozen policy as a :class:`~pss.generators.base.Generator`: the caller supplies the
noise, so PSS steers a policy served elsewhere (``pss serve``, or an openpi server whose policy
takes ``"noise"``) exactly like a local base, with no local copy of it.

Everything a run needs of the base comes from the server's metadata frame (docs/remote-policies.md):
the widths, the noise shape, the family, the checkpoint hash and the normalization statistics,
which are checked against the digest the server announces beside them.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pss.data.normalization import Normalization
from pss.errors import PSSError
from pss.generators.base import (
    Generator,
    GeneratorInputError,
    batch_size,
    bind_observation_spec,
    check_decode_inputs,
    checked_features,
    spec_of,
)
from pss.observation import ObservationSpec
from pss.remote.client import MAX_BYTES, PolicyClient, check_server_url
from pss.remote.obs_map import ObservationMap, ObservationMapError
from pss.tasks import task_spec

DIMS = ("obs_dim", "noise_dim", "horizon", "action_dim")


def raw_values(obs_dim: int, action_dim: int) -> Normalization:
    """The identity normalization: a server that normalizes inside its policy (openpi) takes
    the robot's raw state and returns raw actions. ``2 (x - min) / (max - min + EPS) - 1`` is
    ``x`` exactly for ``min = -1``, ``max = 1 - EPS``."""
    from pss.data.normalization import EPS

    lo, hi = -np.ones(obs_dim), np.full(obs_dim, 1.0 - EPS)
    alo, ahi = -np.ones(action_dim), np.full(action_dim, 1.0 - EPS)
    return Normalization(lo, hi, alo, ahi)


def served_normalization(meta: dict[str, Any], url: str) -> Normalization | None:
    """The statistics a server announces (``None`` if it announces none), checked against its
    ``normalization_hash``: a client that normalized differently would steer another policy."""
    raw = meta.get("normalization")
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise PSSError(
            f"policy server at {url} announces 'normalization' as {type(raw).__name__}; "
            "expected a map of obs_min, obs_max, action_min, action_max"
        )
    try:
        norm = Normalization.from_dict(raw)
    except (PSSError, ValueError, TypeError) as e:
        raise PSSError(f"policy server at {url} announces unreadable normalization ({e})") from None
    digest = meta.get("normalization_hash")
    if digest and norm.digest() != digest:
        raise PSSError(
            f"policy server at {url} announces normalization whose digest {norm.digest()} is not "
            f"its normalization_hash {digest}"
        )
    return norm


class RemoteGenerator:
    """``decode(obs [B, obs_dim], noise [B, D]) -> chunk [B, H, A]`` through a
    :class:`PolicyClient`.

    Dims come from the server's metadata, checked against ``expect`` (a task's widths, a
    normalization digest). ``normalization`` replaces the statistics the server announces (for
    a server that announces none, e.g. a stock openpi server); it must then match the server's
    ``normalization_hash`` where the server announces one.
    """

    def __init__(
        self,
        url: str,
        expect: dict[str, Any] | None = None,
        timeout_s: float = 2.0,
        connect_timeout_s: float = 10.0,
        max_bytes: int = MAX_BYTES,
        normalization: Normalization | None = None,
        obs_map: ObservationMap | None = None,
    ) -> None:
        self.obs_map = obs_map
        if obs_map is not None:  # the map says what the server does not announce
            self.client = PolicyClient(url, None, timeout_s, connect_timeout_s, max_bytes)
            self.url = url
            try:
                self._read_map(obs_map, normalization)
            except BaseException:
                self.client.close()
                raise
            return
        if normalization is not None:
            expect = {**(expect or {}), "normalization_hash": normalization.digest()}
        self.client = PolicyClient(url, expect, timeout_s, connect_timeout_s, max_bytes)
        meta = {**(expect or {}), **self.client.meta}  # what the server does not announce
        missing = [k for k in DIMS if k not in meta]
        if missing:
            self.client.close()
            raise PSSError(
                f"policy server at {url} does not announce {missing}; a PSS run needs them "
                "(pss serve announces them; pass them in expect for another server)"
            )
        self.url = url
        try:
            self._read_dims(meta)
        except BaseException:
            self.client.close()
            raise
        self.device = torch.device("cpu")
        self.metadata: dict[str, Any] = {
            "checkpoint_hash": str(meta.get("checkpoint_hash") or ""),
            "server": url,
        }
        for key in ("task", "server"):
            if key in self.client.meta:
                self.metadata[f"served_{key}"] = self.client.meta[key]
        if meta.get("observation_spec") is not None:  # checked by _read_dims
            self.metadata["observation_spec"] = meta["observation_spec"]
        try:
            self.normalization = normalization or served_normalization(self.client.meta, url)
        except PSSError:
            self.client.close()
            raise

    def _read_dims(self, meta: dict[str, Any]) -> None:
        """The widths, noise shape, family and NFE a server announces, each checked."""
        url = self.url

        def whole(key: str, low: int = 1) -> int:
            v = meta.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise PSSError(
                    f"policy server at {url} announces '{key}' as {v!r}; expected an integer "
                    f">= {low}"
                )
            return int(v)

        self.obs_dim, self.noise_dim = whole("obs_dim"), whole("noise_dim")
        self.horizon, self.action_dim = whole("horizon"), whole("action_dim")
        shape = meta.get("noise_shape")
        if shape is None:  # DPPO-style MLPs and openpi's pi0 denoise the whole chunk
            shape = (
                [self.horizon, self.action_dim]
                if self.horizon * self.action_dim == self.noise_dim
                else [self.noise_dim]
            )
        if not isinstance(shape, (list, tuple)) or not all(
            isinstance(d, (int, np.integer)) and not isinstance(d, bool) and d >= 1 for d in shape
        ):
            raise PSSError(
                f"policy server at {url} announces 'noise_shape' as {shape!r}; expected a list "
                "of positive integers"
            )
        self._noise_shape = tuple(int(d) for d in shape)
        if int(np.prod(self._noise_shape)) != self.noise_dim:
            raise PSSError(
                f"policy server at {url} announces noise_shape {list(self._noise_shape)}, whose "
                f"product is not its noise_dim {self.noise_dim}"
            )
        self.family = str(meta.get("family") or "remote")
        self._nfe = whole("nfe", 0) if meta.get("nfe") is not None else 0
        try:
            spec_of(meta, self.obs_dim)
        except PSSError as e:
            raise PSSError(f"policy server at {url}: {e}") from None

    def _read_map(self, m: ObservationMap, normalization: Normalization | None) -> None:
        """Dims, noise shape and chunk of a server reached through an observation map: the
        server's metadata where it announces them (``noise_shape``, ``action_horizon``),
        otherwise the map's; each checked against the other."""
        url, meta = self.url, self.client.meta
        where = f"policy server at {url} with observation map {m.name or m.source_file!r}"
        served = meta.get("noise_shape")
        if served is not None and m.noise_shape is not None and tuple(served) != m.noise_shape:
            raise PSSError(
                f"{where}: the server announces noise_shape {list(served)}, the map "
                f"{list(m.noise_shape)} (field 'noise.shape')"
            )
        shape = m.noise_shape or (tuple(int(d) for d in served) if served is not None else None)
        if shape is None:
            raise PSSError(
                f"{where}: neither the server's metadata nor the map gives the noise shape; add "
                '"noise": {"shape": [H, W]} to the map (pi0: [50, 32])'
            )
        self._noise_shape = shape
        self.noise_dim = int(np.prod(shape))
        horizon = meta.get("action_horizon", m.action_horizon)
        if m.action_horizon is not None and horizon != m.action_horizon:
            raise PSSError(
                f"{where}: the server announces action_horizon {horizon}, the map "
                f"{m.action_horizon} (field 'actions.horizon')"
            )
        # one map from here on: the server's chunk length where it announces one
        self.obs_map = m = (
            m if horizon is None else dataclasses.replace(m, action_horizon=int(horizon))
        )
        width = m.use[1] - m.use[0] if m.use else m.action_width
        if width is None:
            raise PSSError(
                f"{where}: the map gives neither 'actions.use' nor 'actions.width', so the "
                "robot's action width is unknown"
            )
        steps = m.steps or m.action_horizon or shape[0]
        self.horizon, self.action_dim = int(steps), int(width)
        spec = m.observation_spec
        self.obs_dim = spec.vector_dim
        self.family = str(meta.get("family") or "remote")
        self._nfe = int(meta.get("nfe") or 0)
        self.device = torch.device("cpu")
        self.metadata = {
            "checkpoint_hash": str(meta.get("checkpoint_hash") or f"map:{m.digest}"),
            "server": url,
            "observation_spec": spec.to_json(),
            "obs_map": m.to_json(),
        }
        if m.normalized:  # a PSS base: its statistics, announced or given, checked
            announced = meta.get("normalization_hash")
            if normalization is not None and announced and normalization.digest() != announced:
                raise PSSError(
                    f"{where}: the normalization given has digest {normalization.digest()}, the "
                    f"server announces {announced}"
                )
            self.normalization = normalization or served_normalization(meta, url)
            if self.normalization is None:
                raise PSSError(
                    f"{where}: the map says 'normalized': true, but the server announces no "
                    "statistics; pass --normalization FILE"
                )
        elif meta.get("normalization") is not None:
            raise PSSError(
                f"{where}: the server announces normalization statistics (it takes normalized "
                "states, as pss serve does), but the map sends raw values; set "
                '"normalized": true in the map'
            )
        else:  # the server's policy normalizes (openpi's transforms): raw values both ways
            self.normalization = normalization or raw_values(self.obs_dim, self.action_dim)

    @property
    def observation_spec(self) -> ObservationSpec:
        """The features the server announces (a flat state of ``obs_dim`` when it announces
        none, as openpi's servers do). Over the wire the observation travels as its vector
        part, the flat state a state-conditioned base reads."""
        return spec_of(self.metadata, self.obs_dim)

    @property
    def noise_shape(self) -> tuple[int, ...]:
        return self._noise_shape

    @contextlib.contextmanager
    def patient(self, timeout_s: float) -> Iterator[None]:
        """Wait up to ``timeout_s`` per decode inside the block (a probe's large batches), then
        return to the run's own timeout (a robot's control period)."""
        before = self.client.timeout_s
        self.client.timeout_s = max(before, float(timeout_s))
        try:
            yield
        finally:
            self.client.timeout_s = before

    @property
    def nfe(self) -> int:
        return self._nfe

    @property
    def meta(self) -> dict[str, Any]:
        return self.client.meta

    @property
    def last_timing(self) -> dict[str, float]:
        return self.client.last_timing

    def health(self) -> dict:
        return self.client.health()

    def _decode_mapped(self, obs, noise) -> torch.Tensor:
        """The decode through the observation map: one request per observation, carrying
        consecutive rows of one observation (a probe's) as one batch of noises where the map
        allows (``noise.batch``)."""
        m, spec = self.obs_map, self.observation_spec
        o, w = check_decode_inputs(self, obs, noise)  # the vector part and the noise, checked
        feats = checked_features(spec, obs) if isinstance(obs, Mapping) else {}
        # the vector part in the map's own feature names and order; the frames as given
        rows = {
            **m.observation_spec.without_images().split(o.cpu().numpy()),
            **{k: np.asarray(feats[k]) for k in spec.image_features},
        }
        noise_rows = w.cpu().numpy().reshape(len(w), *self._noise_shape)  # row-major: stated
        out: list[np.ndarray] = []
        i, n = 0, len(w)
        while i < n:
            j = i + 1
            while j < n and j - i < m.noise_batch and _same_row(rows, i, j):
                j += 1
            one = {k: v[i] for k, v in rows.items()}
            if m.noise_batch > 1:  # a batch of noises for one observation
                reply = self.client.call(m.request(one, noise_rows[i:j]))
                out.append(m.chunk(_actions_of(reply, m, self.url), j - i, self.url))
            else:
                reply = self.client.call(m.request(one, noise_rows[i]))
                out.append(m.chunk(_actions_of(reply, m, self.url), None, self.url)[None])
            i = j
        return torch.from_numpy(
            np.concatenate(out, 0)
            if out
            else np.zeros((0, self.horizon, self.action_dim), np.float32)
        )

    def decode(self, obs, noise) -> torch.Tensor:
        """The served decode: the observation's vector part travels as ``"state"`` and, for a
        served visual base, each frame it reads as ``image.<camera>`` (uint8, per row)."""
        spec = self.observation_spec
        if self.obs_map is not None:
            if spec.image_features and not isinstance(obs, Mapping):
                raise GeneratorInputError(
                    f"argument 'obs' must be a dict of the features {', '.join(spec)}: the "
                    "observation map sends camera frames"
                )
            return self._decode_mapped(obs, noise)
        frames = None
        if spec.image_features:
            if not isinstance(obs, Mapping):
                raise GeneratorInputError(
                    f"argument 'obs' must be a dict of the features {', '.join(spec)}: the "
                    "served base reads camera frames"
                )
            checked = checked_features(spec, obs)
            frames = {n: checked[n] for n in spec.image_features}
        o, w = check_decode_inputs(self, obs, noise)
        return torch.from_numpy(
            self.client.infer(
                o.cpu().numpy(), w.cpu().numpy(), features=frames, noise_shape=self.noise_shape
            )
        )

    def sample(self, obs, generator: torch.Generator | None = None) -> torch.Tensor:
        n = batch_size(obs)
        return self.decode(obs, torch.randn(max(n, 0), self.noise_dim, generator=generator))

    def describe(self) -> dict[str, Any]:
        """What ``config.json`` records of this base (the server's metadata, statistics aside)."""
        extra = {"obs_map": self.obs_map.to_json()} if self.obs_map is not None else {}
        return {
            **extra,
            "family": self.family,
            "obs_dim": self.obs_dim,
            "observation_spec": self.observation_spec.to_json(),
            "noise_dim": self.noise_dim,
            "noise_shape": list(self.noise_shape),
            "horizon": self.horizon,
            "action_dim": self.action_dim,
            "nfe": self.nfe,
            "server": self.url,
            "served": {k: v for k, v in self.meta.items() if k != "normalization"},
        }

    def close(self) -> None:
        self.client.close()


def _same_row(rows: dict[str, np.ndarray], i: int, j: int) -> bool:
    return all(np.array_equal(v[i], v[j]) for v in rows.values())


def _actions_of(reply: dict, m: ObservationMap, url: str) -> Any:
    if m.actions_key not in reply:
        raise ObservationMapError(
            f"policy server at {url} answered without '{m.actions_key}' ({sorted(reply)}); the "
            "observation map's field 'actions.key' names the reply's chunk"
        )
    return reply[m.actions_key]


def connect_base(
    url: str,
    task: str | None,
    family: str | None = None,
    normalization: str | Path | None = None,
    timeout_s: float = 30.0,
    connect_timeout_s: float = 10.0,
    local: Generator | None = None,
    obs_map: str | Path | None = None,
) -> tuple[RemoteGenerator, str]:
    """``(generator, task name)`` for the base served at ``url``, with the checks
    :func:`pss.generators.bases.load_frozen_base` makes of a local one.

    ``task`` defaults to the one the server announces. ``local``, a local copy of the served
    base, fills in what the server does not announce (a stock openpi server announces only its
    own metadata) and must match what it does: its widths, its normalization digest. Refuses a
    server that serves another task, widths that do not fit the task, another ``family`` than
    asked (where the server announces one), and a base without normalization statistics
    (neither announced, nor given as ``normalization``, a normalization.npz, nor by ``local``).

    ``obs_map`` (a map file or a shipped map's name, ``pss.remote.obs_map``): the server takes
    its own request layout (an openpi pi0 server); the map gives the noise shape, the chunk
    and the features, and ``local`` is not needed.
    """
    check_server_url(url)
    norm = Normalization.load(normalization) if normalization is not None else None
    layout = ObservationMap.load(obs_map) if obs_map is not None else None
    expect = None
    if local is not None and layout is None:
        expect = {k: int(getattr(local, k)) for k in DIMS}
        norm = norm or local.normalization
    gen = RemoteGenerator(
        url, expect, timeout_s, connect_timeout_s, normalization=norm, obs_map=layout
    )
    if local is not None and not gen.metadata["checkpoint_hash"]:
        gen.metadata["checkpoint_hash"] = str(local.metadata.get("checkpoint_hash") or "")
    try:
        served = str(gen.meta.get("task") or "") or None
        if task is None and served is None:
            raise PSSError(f"policy server at {url} does not announce its task; pass --task")
        spec = task_spec(task or served)  # type: ignore[arg-type]
        if served and task_spec(served).name not in (spec.name, spec.bases_of):
            raise PSSError(
                f"policy server at {url} serves a base for '{served}', not '{spec.name}'"
            )
        if (gen.obs_dim, gen.action_dim) != (spec.obs_dim, spec.action_dim):
            raise PSSError(
                f"policy server at {url} has obs/action dims {gen.obs_dim}/{gen.action_dim}, but "
                f"task '{spec.name}' needs {spec.obs_dim}/{spec.action_dim}"
            )
        if family is not None and gen.family in ("diffusion", "flow") and gen.family != family:
            raise PSSError(
                f"policy server at {url} serves a {gen.family} base; the run asks for family "
                f"'{family}' (pass --family {gen.family})"
            )
        if gen.normalization is None:
            raise PSSError(
                f"policy server at {url} announces no normalization statistics; pass "
                "--normalization FILE (the base's normalization.npz)"
            )
        bind_observation_spec(gen, spec.observation_spec, f"policy server at {url}")
    except PSSError:
        gen.close()
        raise
    return gen, spec.name
