"""The one builder both loops call: frozen base -> steering basis -> latent map -> learner, and
a trained actor back from a run folder.

``pss train`` (the simulated runner) and ``pss robot train`` (the state machine) differ only in
the unit of one learner step: a vector step of ``n_envs`` transitions in simulation, one block
(one transition) on the robot. :func:`make_learner` converts the config's update rate and
warm-up into that unit, so both loops learn at the same rate per collected transition
(docs/learning.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from pss.errors import PSSError
from pss.generators.base import Generator, observation_spec_of
from pss.generators.bases import load_frozen_base
from pss.learning.base_features import with_base_features
from pss.learning.config import TrainConfig
from pss.learning.learner import Learner, WriteHook, load_run_checkpoint, restored_basis
from pss.learning.reprobe import Reprobe
from pss.learning.run_folder import load_run_config
from pss.observation import ObservationSpec
from pss.rl.sac import make_actor
from pss.steering.adaptive import ClusteredBasis, LocalBasis, StateBasis
from pss.steering.basis import SteeringBasis, make_basis
from pss.steering.latent_map import LatentMap
from pss.steering.measure import run_probe
from pss.utils.checkpoint import safe_torch_load
from pss.utils.common import derive_seed
from pss.utils.figures import plot_spectrum

Loop = Literal["sim", "robot"]


def load_base(cfg: TrainConfig, device: torch.device) -> tuple[Generator, Path | None]:
    """The run's frozen generator and its checkpoint: the base served at ``cfg.server`` (no
    local checkpoint: ``None``), ``cfg.checkpoint``, or the built-in base of task/family."""
    if cfg.server is not None:
        from pss.remote.generator import connect_base

        local, ck = None, None
        if cfg.checkpoint is not None:  # a local copy: what the server does not announce
            local, ck, _ = load_frozen_base(
                cfg.task, cfg.checkpoint, cfg.family, cfg.normalization, device
            )
        gen, _ = connect_base(
            cfg.server,
            cfg.task,
            cfg.family,
            None if local is not None else cfg.normalization,
            cfg.server_timeout_s,
            local=local,
            obs_map=cfg.obs_map,
        )
        return gen, ck
    gen, ck, _ = load_frozen_base(
        cfg.task,
        cfg.checkpoint,
        cfg.family,
        cfg.normalization,
        device,
        cfg.visual_base,
        cfg.base_horizon,
    )
    return gen, ck


def prepare_basis(
    cfg: TrainConfig, gen: Generator, out: Path, probe_gen: Generator | None = None
) -> SteeringBasis | None:
    """The run's basis: reuse ``out/basis.npz`` (resume), rebuild from ``basis_file``'s spectrum,
    or probe ``probe_gen`` (default ``gen``) on the task; with ``cfg.adapt == "cluster"`` also
    fit ``out/clusters.npz`` (:func:`fit_cluster_file`). ``None`` for full latent."""
    if cfg.mode == "full":
        return None
    if cfg.k > gen.noise_dim:
        raise PSSError(
            f"field 'k' must be <= the base's noise dimension D={gen.noise_dim}, got {cfg.k}"
        )
    b = _global_basis(cfg, gen, out, probe_gen)
    if cfg.adapt == "cluster" and not (out / CLUSTERS_FILE).exists():
        fit_cluster_file(cfg, probe_gen or gen, b, out)
    return b


CLUSTERS_FILE = "clusters.npz"
"""The clustered variant's centroids and bases in a run folder (adapt = cluster)."""


def fit_cluster_file(cfg: TrainConfig, gen: Generator, basis: SteeringBasis, out: Path) -> None:
    """Fit ``out/clusters.npz``: ``cfg.adapt_states`` probe states of fresh frozen-policy
    rollouts (their own seed streams), one finite-difference response each, k-means on the
    states (pss.steering.adaptive.fit_clusters), each cluster's top-k aligned to ``basis``."""
    import numpy as np

    from pss.steering.adaptive import fit_clusters
    from pss.steering.measure import probe_states
    from pss.steering.probe import jacobian_responses, response_matrices

    seed = derive_seed(cfg.seed, "clusters")
    states = probe_states(gen, cfg.task, cfg.adapt_states, seed=seed, n_envs=min(cfg.n_envs, 4))
    w = np.random.default_rng(seed).standard_normal((cfg.adapt_states, gen.noise_dim))
    R = (
        jacobian_responses(gen, states, w)
        if cfg.probe_method == "jacobian"
        else response_matrices(gen, states, w, cfg.probe_delta)
    )
    cl = fit_clusters(gen, states, R, basis.Vk, cfg.adapt_clusters, seed)
    cl.save(out / CLUSTERS_FILE, gen.metadata.get("checkpoint_hash", ""))


def _global_basis(
    cfg: TrainConfig, gen: Generator, out: Path, probe_gen: Generator | None
) -> SteeringBasis:
    h = gen.metadata.get("checkpoint_hash", "")
    path = out / "basis.npz"
    if path.exists():
        b = SteeringBasis.load(path, h, gen.noise_dim)
        if (b.k, b.kind) != (cfg.k, cfg.basis):
            raise PSSError(
                f"run folder basis has k={b.k}, kind={b.kind}; config asks k={cfg.k}, kind={cfg.basis}"
            )
        return b
    if cfg.basis_file is not None:
        src = SteeringBasis.load(cfg.basis_file, h, gen.noise_dim)
        if src.spectrum is None:
            raise PSSError(
                f"basis file '{cfg.basis_file}' carries no spectrum to rebuild k={cfg.k} from"
            )
        b = make_basis(src.spectrum, cfg.k, cfg.basis, cfg.basis_seed)
        b.save(path)
        plot_spectrum(src.spectrum.energy, out / "spectrum.png", cfg.k)
        return b
    run_probe(
        probe_gen or gen,
        cfg.task,
        out,
        cfg.probe_n,
        cfg.probe_delta,
        cfg.k,
        cfg.seed,
        min(cfg.n_envs, 4),
        cfg.basis,
        basis_seed=cfg.basis_seed,
        method=cfg.probe_method,
        directions=cfg.probe_directions,
    )
    return SteeringBasis.load(path, h, gen.noise_dim)


def latent_map(
    cfg: TrainConfig, gen: Generator, basis: SteeringBasis | None, out: Path | None = None
) -> LatentMap:
    """The run's latent map (the bound, the basis, the complement's seeded stream) and, with
    ``cfg.adapt`` cluster or local, its state-adaptive basis (``out``: the run folder that
    holds the clusters)."""
    return LatentMap(
        gen,
        basis,
        cfg.bound,
        derive_seed(cfg.seed, "complement"),
        state_basis(cfg, gen, basis, out),
    )


def state_basis(
    cfg: TrainConfig, gen: Generator, basis: SteeringBasis | None, out: Path | None
) -> StateBasis | None:
    """The per-decode basis of ``cfg.adapt`` (cluster: ``out/clusters.npz``; local: measured
    at each decode); ``None`` for global and reprobe, which steer along one basis at a time."""
    if cfg.adapt in ("global", "reprobe") or basis is None:
        return None
    if cfg.adapt == "cluster":
        if out is None or not (out / CLUSTERS_FILE).exists():
            raise PSSError(
                f"field 'adapt' is 'cluster' but the run folder has no {CLUSTERS_FILE} "
                "(prepare_basis fits it)"
            )
        return ClusteredBasis.load(
            gen, out / CLUSTERS_FILE, gen.metadata.get("checkpoint_hash", "")
        )
    return LocalBasis(
        gen,
        basis.Vk,
        cfg.adapt_local_draws,
        cfg.probe_delta,
        cfg.probe_method,
        derive_seed(cfg.seed, "local-basis"),
    )


def reprobe_schedule(cfg: TrainConfig) -> Reprobe | None:
    """The re-probe schedule of ``adapt = "reprobe"`` (else ``None``)."""
    if cfg.adapt != "reprobe":
        return None
    return Reprobe(
        cfg.adapt_every,
        cfg.adapt_states,
        cfg.probe_delta,
        cfg.probe_method,
        derive_seed(cfg.seed, "reprobe"),
    )


def sac_observation_spec(cfg: TrainConfig, gen: Generator) -> ObservationSpec:
    """What SAC observes: the base's features, and with ``cfg.camera`` the camera's frame
    after them (a state base never reads that frame: pixel SAC on a state base). With
    ``cfg.sac_image_encoder == "base"`` the frames the base reads are replaced by its frozen
    encoder's features of them (pss.learning.base_features)."""
    spec = observation_spec_of(gen)
    if cfg.camera is not None and f"image.{cfg.camera}" not in spec:
        spec = spec.with_camera(cfg.camera, cfg.image_size)
    if cfg.sac_image_encoder == "base":
        spec = with_base_features(spec, gen)
    return spec


def learner_rate(cfg: TrainConfig, loop: Loop) -> tuple[float, int]:
    """``(gradient steps per learner step, warm-up learner steps)`` for ``loop``: per vector
    step in simulation, per block (= per transition) on the robot, the same per transition."""
    if loop == "sim":
        return cfg.gradient_steps_per_vector_step, cfg.warmup_steps
    return cfg.gradient_steps_per_transition, cfg.warmup_steps * cfg.n_envs


def make_learner(
    cfg: TrainConfig,
    gen: Generator,
    basis: SteeringBasis | None,
    out: Path,
    device: torch.device,
    *,
    loop: Loop = "sim",
    gradient_steps_per_step: float | None = None,
    warmup_steps: int | None = None,
    on_write: WriteHook | None = None,
    observation_spec: ObservationSpec | None = None,
) -> Learner:
    """The run's :class:`Learner`, its rate and warm-up in ``loop``'s unit (or as given).
    ``observation_spec``: what SAC observes when not :func:`sac_observation_spec` (a robot
    adapter's features, cameras included; with ``sac_image_encoder == "base"`` the frames the
    base reads become its features of them)."""
    rate, warm = learner_rate(cfg, loop)
    if loop == "robot" and cfg.adapt == "reprobe":
        raise PSSError(
            "field 'adapt': a re-probe runs in simulation (pss train); a robot session steers "
            "along a fixed, clustered or local basis"
        )
    if observation_spec is not None and cfg.sac_image_encoder == "base":
        observation_spec = with_base_features(observation_spec, gen)
    return Learner(
        out,
        # what the base reads (bound to the task's or the robot's named features), and a frame
        observation_spec or sac_observation_spec(cfg, gen),
        latent_map(cfg, gen, basis, out),
        cfg.sac,
        gradient_steps_per_step=rate
        if gradient_steps_per_step is None
        else gradient_steps_per_step,
        warmup_steps=warm if warmup_steps is None else warmup_steps,
        replay_capacity=cfg.replay_capacity,
        device=device,
        seed=cfg.seed,
        on_write=on_write,
        reprobe=reprobe_schedule(cfg),
    )


@dataclass
class TrainedActor:
    """A run's actor with what it needs to act: the config, the base and the latent map."""

    cfg: TrainConfig
    gen: Generator
    latent: LatentMap
    actor: nn.Module
    """Eval-mode, frozen: ``sample(obs [B, o]) -> (z [B, k or D], log pi)``."""
    env_steps: int
    """Env steps the run had made when this actor was saved."""
    path: Path


def load_actor(
    run_dir: str | Path,
    device: torch.device,
    best: bool = False,
    gen: Generator | None = None,
) -> TrainedActor:
    """The latest (or best) actor of a ``pss train`` or ``pss robot train`` folder.

    ``gen`` replaces the recorded base (a remote generator with the same dims, say).
    """
    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    owned = gen is None
    if gen is None:
        gen, _ = load_base(cfg, device)
    try:
        return _load_actor(run_dir, cfg, gen, device, best)
    except BaseException:
        if owned:
            gen.close()  # a served base's connection
        raise


def _load_actor(
    run_dir: Path, cfg: TrainConfig, gen: Generator, device: torch.device, best: bool
) -> TrainedActor:
    from pss.utils.common import read_json

    recorded = read_json(run_dir / "config.json", "run configuration").get("checkpoint_hash")
    now = gen.metadata.get("checkpoint_hash")
    if recorded and now and recorded != now:  # full latent has no basis to say so
        raise PSSError(
            f"'{run_dir}' was trained on the base with checkpoint hash {recorded}; this base "
            f"has {now}"
        )
    basis = (
        SteeringBasis.load(
            run_dir / "basis.npz", gen.metadata.get("checkpoint_hash"), gen.noise_dim
        )
        if cfg.mode == "pss"
        else None
    )
    path = run_dir / "checkpoints" / ("best_actor.pt" if best else "latest.pt")
    if not path.exists():
        raise PSSError(
            f"'{path}' does not exist yet (the run has not written its first checkpoint)"
        )
    spec = sac_observation_spec(cfg, gen)
    if best:
        st = safe_torch_load(path, "actor checkpoint", device)
        actor_sd, steps = st["actor"], st["env_steps"]
    else:
        st = load_run_checkpoint(path, device)
        actor_sd, steps = st["sac"]["actor"], st["counters"]["env_steps"]
        if st["sac"].get("observation_spec") is not None:  # what it observed (a robot's cameras)
            spec = ObservationSpec.from_json(st["sac"]["observation_spec"], f"'{path}'")
    if st.get("adapt"):  # a re-probed run acts along the basis it had when this actor was saved
        basis = restored_basis(basis, st["adapt"]["V"])
    latent = latent_map(cfg, gen, basis, run_dir)
    actor = make_actor(spec, latent.action_dim, cfg.bound, cfg.sac)
    try:
        actor.load_state_dict(actor_sd)
    except (RuntimeError, KeyError) as e:
        raise PSSError(
            f"actor in '{path}' does not fit the run's recorded networks ({str(e).splitlines()[0]})"
        ) from None
    actor.to(device).eval().requires_grad_(False)
    return TrainedActor(cfg, gen, latent, actor, int(steps), path)
