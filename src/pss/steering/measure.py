"""Measuring a base on a task: probe states from rollouts of the frozen policy, the response
spectrum of its decoder there (``steering/probe.py``, paper Eq. fd), and the files a run folder
or ``pss probe`` keeps: ``spectrum.json``, ``spectrum.png`` and ``basis.npz``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pss.envs.vector import episode_ends, make_vector_env, workers_closed
from pss.errors import PSSError
from pss.generators.base import (
    Generator,
    base_inputs,
    camera_options,
    concat_rows,
    conditioning,
    observation_spec_of,
    take_rows,
)
from pss.steering.basis import BasisKind, make_basis
from pss.steering.probe import ResponseSpectrum, response_spectrum
from pss.tasks import task_spec
from pss.utils.common import derive_seed, progress_bar, write_json
from pss.utils.figures import plot_spectrum


def probe_states(
    gen: Generator,
    task: str,
    n: int,
    seed: int = 0,
    n_envs: int = 4,
    min_episodes: int | None = None,
    progress: bool = False,
) -> np.ndarray | dict[str, np.ndarray]:
    """``[n, obs_dim]`` normalized observations at query times of frozen-policy rollouts with
    i.i.d. N(0, I) noise, drawn uniformly without replacement from all visited query states.

    For a task with named features each state is what the base conditions on: their vector
    part (``pss.generators.base.conditioning``), the rows the probe's decodes read. A base
    that reads a camera gets ``{feature: [n, ...]}``, its frames rendered by the rollouts."""
    if n < 1:
        raise PSSError(f"field 'n' must be >= 1, got {n}")
    if gen.normalization is None:
        raise PSSError("the generator has no normalization statistics; pass --normalization")
    min_episodes = min_episodes or max(4, n // 8)
    venv = make_vector_env(
        task, n_envs, gen.normalization, chunk_horizon=gen.horizon, **camera_options(gen)
    )
    g = torch.Generator(device=gen.device).manual_seed(derive_seed(seed, "probe-policy"))
    seen: list[np.ndarray] = []
    episodes = 0
    # the bar counts the min_episodes finished rollouts that collection waits for
    bar = progress_bar(
        total=min_episodes, desc="probe rollouts", unit="episode", disable=not progress
    )
    with workers_closed(lambda: [venv]):
        try:
            obs, _ = venv.reset(seed=derive_seed(seed, "probe-episodes"))
            while episodes < min_episodes or len(seen) < n:
                state = base_inputs(gen, obs)
                seen.append(state)
                chunk = gen.sample(state, generator=g).cpu().numpy()
                obs, _, term, trunc, _ = venv.step(chunk)
                ended = int(episode_ends(term, trunc).sum())
                episodes += ended
                bar.update(min(ended, max(0, min_episodes - bar.n)))
        finally:
            bar.close()
    pool = concat_rows(seen)
    size = len(next(iter(pool.values()))) if isinstance(pool, dict) else len(pool)
    rng = np.random.default_rng(derive_seed(seed, "probe-states"))
    idx = rng.choice(size, size=n, replace=size < n)
    return take_rows(pool, np.sort(idx))


def recorded_states(
    gen: Generator, path: str | Path, n: int, seed: int = 0, raw: bool = False
) -> np.ndarray | dict[str, np.ndarray]:
    """``[n, obs_dim]`` probe states read from an ``.npz`` of recorded observations (a robot
    with no simulator): one ``state`` array ``[M, obs_dim]``, or one array ``[M, ...]`` per
    feature of the base's observation spec. ``raw``: the file holds the robot's units, which
    the base's statistics normalize. With ``M > n``, ``n`` rows are drawn without replacement
    (seeded as the rollouts' states are); ``M < n`` is refused."""
    from pss.utils.common import load_npz

    spec = observation_spec_of(gen)
    f = load_npz(path, "recorded states")
    if "state" in f and (spec.is_state or set(f) == {"state"}):
        obs = np.asarray(f["state"])
        if obs.ndim != 2 or obs.shape[1] != gen.obs_dim:
            named = (
                ""
                if spec.is_state
                else f", or the file must hold the features {', '.join(spec)} (missing "
                + ", ".join(k for k in spec if k not in f)
                + ")"
            )
            raise PSSError(
                f"recorded states '{path}': 'state' must have shape [M, {gen.obs_dim}], got "
                f"{list(obs.shape)}{named}"
            )
    else:
        missing = [k for k in spec if k not in f]
        if missing:
            raise PSSError(
                f"recorded states '{path}' must hold 'state' [M, {gen.obs_dim}] or the "
                f"features {', '.join(spec)}; missing {', '.join(missing)}"
            )
        try:
            if spec.image_features:  # a visual base: its features, frames among them
                return _recorded_features(gen, spec, {k: f[k] for k in spec}, n, seed, raw, path)
            obs = np.asarray(conditioning(spec, {k: f[k] for k in spec}))
        except PSSError as e:
            raise PSSError(f"recorded states '{path}': {e}") from None
    if not np.issubdtype(obs.dtype, np.number) or not np.isfinite(obs).all():
        raise PSSError(f"recorded states '{path}' must be finite numbers")
    if raw:
        if gen.normalization is None:
            raise PSSError("raw recorded states need the base's normalization statistics")
        obs = gen.normalization.normalize_obs(obs.astype(np.float64))
    m = len(obs)
    if m < n:
        raise PSSError(f"recorded states '{path}' hold {m} states; pass --n {m} or fewer")
    rng = np.random.default_rng(derive_seed(seed, "probe-states"))
    idx = rng.choice(m, size=n, replace=False) if m > n else np.arange(m)
    return np.asarray(obs[np.sort(idx)], np.float32)


def _recorded_features(gen, spec, feats: dict, n: int, seed: int, raw: bool, path) -> dict:
    """:func:`recorded_states` for a base that reads images: ``{feature: [n, ...]}`` checked
    against its spec, the vector features normalized when ``raw``."""
    checked = spec.as_dict(feats, batched=True, what="the file")
    m = len(next(iter(checked.values())))
    if m < n:
        raise PSSError(f"holds {m} states; pass --n {m} or fewer")
    for name, feat in spec.items():
        if feat.kind == "vector" and not np.isfinite(checked[name]).all():
            raise PSSError(f"feature '{name}' must be finite numbers")
    if raw:
        if gen.normalization is None or len(spec) - len(spec.image_features) != 1:
            raise PSSError(
                "raw recorded states of a visual base need one vector feature and the "
                "base's normalization statistics"
            )
        vec = next(k for k, f in spec.items() if f.kind == "vector")
        checked[vec] = gen.normalization.normalize_obs(checked[vec].astype(np.float64)).astype(
            np.float32
        )
    rng = np.random.default_rng(derive_seed(seed, "probe-states"))
    idx = rng.choice(m, size=n, replace=False) if m > n else np.arange(m)
    return take_rows(checked, np.sort(idx))


def device_batch(gen: Generator, max_batch: int) -> int:
    """On a GPU, as many decode rows at once as a quarter of the free memory holds (all N(D+1)
    rows in one batch for the paper's probe); on the CPU, ``max_batch`` as given. A base that
    reads a camera decodes at most 1024 rows at once: every row carries a frame through the
    image encoder."""
    if observation_spec_of(gen).image_features:
        return min(max_batch, 1024)
    if gen.device.type != "cuda":
        return max_batch
    free, _ = torch.cuda.mem_get_info(gen.device)
    config = getattr(gen, "config", None)  # DPPO's MLPs say how wide they are
    dims = getattr(getattr(config, "backbone", None), "mlp_dims", None) or (1024,)
    width = max(dims) * 4  # activations per row, bytes
    return max(max_batch, int(free // 4 // max(width * 8, 1)))


def run_probe(
    gen: Generator,
    task: str,
    out: Path,
    n: int = 64,
    delta: float = 0.05,
    k: int = 8,
    seed: int = 0,
    n_envs: int = 4,
    basis_kind: BasisKind = "top",
    max_batch: int = 8192,
    basis_seed: int = 0,
    progress: bool = False,
    states: np.ndarray | None = None,
    method: str = "fd",
    directions: int = 64,
) -> ResponseSpectrum:
    """Probe ``gen`` on ``task``; writes spectrum.json / spectrum.png / basis.npz into ``out``.
    ``states`` (``[n, obs_dim]``, e.g. :func:`recorded_states`) replace the rollouts' states.
    ``method``: ``fd`` (the reference), ``jacobian`` or ``sketch`` (``directions`` Gaussian
    directions per state; pss.steering.probe)."""
    if method == "sketch" and basis_kind == "least":
        raise PSSError(
            "field 'basis': 'least' needs the whole spectrum, which 'sketch' does not resolve "
            "(use --method fd or jacobian)"
        )
    task = task_spec(task).name
    max_batch = device_batch(gen, max_batch)
    recorded = states is not None
    if states is None:
        states = probe_states(gen, task, n, seed, n_envs, progress=progress)
    g = torch.Generator().manual_seed(derive_seed(seed, "probe-noise"))
    w = torch.randn(n, gen.noise_dim, generator=g)  # one base noise per probe state
    spec = response_spectrum(
        gen,
        states,
        w,
        delta,
        max_batch,
        gen.metadata.get("checkpoint_hash", ""),
        method=method,
        k=min(k, gen.noise_dim),
        directions=directions,
        seed=derive_seed(seed, "probe-sketch"),
    )
    spec = ResponseSpectrum(
        spec.eigenvalues,
        spec.eigenvectors,
        spec.gram,
        spec.n_states,
        spec.delta,
        spec.checkpoint_hash,
        spec.seconds,
        {
            **spec.meta,
            "task": task,
            "family": gen.family,
            "k": k,
            "E_k": spec.energy_at(min(k, spec.dim)),
            "isotropic_k": min(k, spec.dim) / spec.dim,
            "seed": seed,
            **({"states": "recorded"} if recorded else {}),
        },
    )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "spectrum.json", spec.to_json())
    plot_spectrum(
        spec.energy,
        out / "spectrum.png",
        min(k, spec.dim),
        f"{gen.family} on {task} (N={n}, δ={delta})",
    )
    make_basis(spec, min(k, spec.dim), basis_kind, basis_seed).save(out / "basis.npz")
    return spec
