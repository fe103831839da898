"""The configuration of a learning run: :class:`TrainConfig`, whose defaults are the paper's
Diffusion-Lift PSS settings (docs/presets.md), and the marker of its *operational* fields.

An operational field changes how a run is carried out (where, how fast, what it prints), never
what it learns; a resumed run may change it, a reused run need not match it
(``pss.learning.run_folder``). Every other field is part of what the run computes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pss.errors import PSSError
from pss.rl.sac import SACConfig
from pss.steering.basis import BasisKind
from pss.tasks import task_spec
from pss.utils.fields import operational, ranged


@dataclass
class TrainConfig:
    """Online SAC on the noise of a frozen generator. The defaults are the paper's Diffusion-Lift
    PSS (preset ``diffusion-lift-pss``; docs/presets.md)."""

    task: str = "robomimic-lift"
    family: Literal["diffusion", "flow"] = "diffusion"
    """Generator family (selects the built-in base when --checkpoint is omitted)."""
    checkpoint: Path | None = None
    """Frozen generator (PSS or DPPO format); default: the built-in base of task/family."""
    normalization: Path | None = None
    """DPPO checkpoints: normalization.npz (default: next to the checkpoint). With --server:
    the served base's statistics, for a server that does not announce them."""
    server: str | None = operational(None)
    """Steer the base served at ws://HOST:PORT (pss serve, or an openpi server whose policy takes
    "noise") instead of a local checkpoint: its widths, noise shape, normalization and checkpoint
    hash come from the server's metadata (docs/remote-policies.md). With --checkpoint too, that
    local copy fills in what the server does not announce (a stock openpi server) and must match
    what it does. Where it is served may change on resume; what is served may not (the checkpoint
    hash is checked)."""
    server_timeout_s: ranged(float, gt=0) = operational(30.0)
    """With --server: seconds to wait for one decode before the run stops with an error."""
    obs_map: str | None = None
    """With --server: an observation map (a .json/.toml file, or a shipped map: openpi-libero,
    openpi-aloha, fetch-pi0-libero) for a server with its own request layout, such as an
    openpi pi0 server: its keys, image sizes and layouts, prompt, noise shape and the action
    columns the robot uses (docs/remote-policies.md)."""
    mode: Literal["pss", "full"] = "pss"
    """pss: SAC acts on z in R^k, complement resampled; full: SAC acts on w in R^D (DSRL)."""
    k: ranged(int, ge=1) = 8
    """Controlled directions (PSS)."""
    basis: BasisKind = "top"
    """top (leading response eigenvectors), random (Haar) or least."""
    basis_seed: int = 0
    adapt: Literal["global", "reprobe", "cluster", "local"] = "global"
    """How the controlled directions follow the state (PSS; docs/adaptive.md). global: one basis
    probed before training, the paper's PSS. reprobe: the Gram measured again every adapt_every
    env steps over the newest adapt_states replay states, the stored actions re-expressed in the
    new basis. cluster: one basis per k-means cluster (adapt_clusters) of adapt_states probe
    states, the decode's cluster the nearest. local: each decode's state's own top-k, measured
    at decode time (adapt_local_draws noises; fd, or jacobian with --probe-method jacobian).
    Every adaptive basis is aligned to the previous or global one by orthogonal Procrustes."""
    adapt_every: ranged(int, ge=1) = 5_000
    """With adapt reprobe: env steps between re-probes (the first comes after the warm-up)."""
    adapt_states: ranged(int, ge=1) = 256
    """With adapt reprobe: the newest replay states each re-probe measures; with cluster: the
    probe states the clusters are fit on."""
    adapt_clusters: ranged(int, ge=1) = 4
    """With adapt cluster: k-means clusters (bases)."""
    adapt_local_draws: ranged(int, ge=1) = 2
    """With adapt local: fixed prior noises each state's response is measured at (the same
    for every state, so its basis is a function of the state)."""
    basis_file: Path | None = None
    """Use this basis.npz instead of probing (must belong to the same checkpoint)."""
    probe_n: ranged(int, ge=1) = 64
    probe_delta: ranged(float, gt=0) = 0.05
    probe_method: Literal["fd", "jacobian", "sketch"] = "fd"
    """How the run's probe measures the response (``pss probe --method``): fd, the paper's
    finite differences, N (D + 1) decodes; jacobian, exact, a local torch base; sketch, 2 +
    probe_directions + 2k decodes per state, for a served base with a large D (pi0: 1600)."""
    probe_directions: ranged(int, ge=1) = 64
    """With probe_method sketch: Gaussian directions per state."""
    bound: ranged(float, gt=0) = 1.5
    """Latent action bound b: actions in [-b, b] (DSRL 1.5; the paper's Flow-Square PSS uses 1)."""
    camera: str | None = None
    """A simulator camera whose frames SAC observes beside the task's features, as the feature
    image.<camera> (uint8; pixel SAC, docs/visual.md): Fetch's external_camera_0, or RoboMimic's
    agentview / robot0_eye_in_hand. The base keeps reading its own features."""
    image_size: ranged(int, ge=8) = 64
    """Side of the square camera frame, in pixels (with --camera)."""
    visual_base: bool = False
    """Without --checkpoint: steer the task's built-in visual base (it reads a camera frame and
    the robot's proprioception, never the object's state; docs/visual.md) instead of its state
    base. The envs render the base's camera."""
    base_horizon: ranged(int | None, ge=1) = None
    """Without --checkpoint: the task's built-in long-chunk base with chunks of this length
    (<task>_<family>_h<H>.pt; Fetch pick-and-place ships flow and diffusion H = 8, the robot
    default). Unset: the standard H = 4 base."""
    sac_image_encoder: Literal["sac", "base"] = "sac"
    """How SAC sees a camera frame: 'sac' trains its own convolutional encoder with the critic's
    loss (DrQ-v2, pixel SAC); 'base' borrows a visual base's frozen image encoder, each frame
    encoded once and its features (features.<camera>) stored in the replay in place of the
    frame, so SAC runs at the speed of a state SAC (docs/visual.md)."""
    n_envs: ranged(int, ge=1) = 4
    total_env_steps: ranged(int, ge=1) = 2_000_000
    eval_every: ranged(int, ge=1) = 48_000
    """Env steps between evaluations (48k Lift/Can, 64k Square); a checkpoint follows each."""
    eval_episodes: ranged(int, ge=1) = 200
    eval_n_envs: ranged(int, ge=1) = operational(4)
    eval_at_start: bool = True
    eval_policy: Literal["stochastic", "mean", "both"] = "stochastic"
    """stochastic: evaluations score samples of the actor (the paper's protocol); mean: the
    Gaussian's mean (the deterministic action); both: evals.csv stays stochastic and a mean-action
    evaluation on the same episodes is logged beside it (eval/mean_action_success_rate), at twice
    the evaluation cost."""
    eval_base: bool = False
    """Also evaluate the frozen base (prior noise) on the first evaluation's episode seeds and log
    it as eval/base_success_rate: the reference the curve should beat."""
    warmup_steps: ranged(int, ge=0) = 1500
    """Vector steps acting with prior noise (clipped to the bound) before SAC acts and learns."""
    updates_per_vector_step: ranged(float, ge=0) = 30.0
    """SAC gradient steps per *vector* step of n_envs transitions: DSRL's `utd`, which the paper
    reports as "updates per transition" (30 Lift, 20 otherwise; with 4 envs that is 7.5 / 5
    gradient steps per collected transition). Ignored when --updates-per-transition is set."""
    updates_per_transition: ranged(float | None, ge=0) = None
    """The paper's wording read literally: this many gradient steps per collected transition,
    i.e. x n_envs per vector step (4x DSRL's updates and learner time). Unset by default."""
    reward_offset: float = -1.0
    """Added to the reward of every executed low-level step (DSRL's success - 1)."""
    reward_scale: ranged(float, gt=0) = 1.0
    end_on_success: bool = False
    """End a training episode at its first success. False (DSRL/DPPO): episodes run to the time
    limit and the reward stays at 1 + reward_offset while success holds. Evaluation always ends
    at the first success."""
    time_limit_terminal: bool = False
    """Store a training episode's time limit as a terminal (no bootstrap), as DSRL's chunk
    wrapper and SB3 do. Default: bootstrap through it (a time limit is not a termination)."""
    sac: SACConfig = field(default_factory=SACConfig)
    replay_capacity: ranged(int, ge=1) = 1_000_000
    seed: int = 0
    device: str = operational("auto")
    threads: ranged(int, ge=0) = operational(1)
    """torch CPU threads of the learner (1 is fastest on 2 cores next to the env workers)."""
    run_dir: Path | None = operational(None)
    """Run folder (default runs/<name>-s<seed>)."""
    name: str = "diffusion-lift-pss"
    log_every: ranged(int, ge=1) = operational(2000)
    """Env steps between train/* log lines."""
    progress: bool = operational(True)
    estimate_only: bool = operational(False)
    """Print what the run will cost (updates, env steps, a time measured on this machine) and exit."""

    def validate(self) -> None:
        checks = [
            ("k", self.k >= 1, "an integer >= 1"),
            ("bound", self.bound > 0, "a positive number"),
            ("n_envs", self.n_envs >= 1, "an integer >= 1"),
            ("total_env_steps", self.total_env_steps >= 1, "an integer >= 1"),
            ("eval_every", self.eval_every >= 1, "an integer >= 1"),
            ("eval_episodes", self.eval_episodes >= 1, "an integer >= 1"),
            ("updates_per_vector_step", self.updates_per_vector_step >= 0, "a number >= 0"),
            (
                "updates_per_transition",
                self.updates_per_transition is None or self.updates_per_transition >= 0,
                "a number >= 0 (or unset)",
            ),
            ("warmup_steps", self.warmup_steps >= 0, "an integer >= 0"),
            ("probe_n", self.probe_n >= 1, "an integer >= 1"),
            ("probe_delta", self.probe_delta > 0, "a positive number"),
            ("probe_directions", self.probe_directions >= 1, "an integer >= 1"),
            ("eval_n_envs", self.eval_n_envs >= 1, "an integer >= 1"),
            ("replay_capacity", self.replay_capacity >= 1, "an integer >= 1"),
            ("reward_scale", self.reward_scale > 0, "a positive number"),
            ("log_every", self.log_every >= 1, "an integer >= 1"),
            ("threads", self.threads >= 0, "an integer >= 0 (0: torch's default)"),
            ("server_timeout_s", self.server_timeout_s > 0, "a positive number"),
            ("image_size", self.image_size >= 8, "an integer >= 8"),
            ("adapt_every", self.adapt_every >= 1, "an integer >= 1"),
            ("adapt_states", self.adapt_states >= 1, "an integer >= 1"),
            ("adapt_clusters", self.adapt_clusters >= 1, "an integer >= 1"),
            ("adapt_local_draws", self.adapt_local_draws >= 1, "an integer >= 1"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise PSSError(f"field '{name}' must be {expected}, got {getattr(self, name)!r}")
        task_spec(self.task)
        if self.server is not None:
            from pss.remote.client import check_server_url

            check_server_url(self.server)
        if self.base_horizon is not None and (
            self.checkpoint is not None or self.server is not None
        ):
            raise PSSError(
                "field 'base_horizon' picks a built-in base; --checkpoint or --server already "
                "names the base (leave one out)"
            )
        if self.adapt != "global":
            if self.mode != "pss":
                raise PSSError(
                    f"field 'adapt' is {self.adapt!r}: an adaptive basis steers PSS's k "
                    "directions; full latent has no basis (use --mode pss or --adapt global)"
                )
            if self.basis != "top":
                raise PSSError(
                    f"field 'adapt' is {self.adapt!r}: it adapts the top directions; --basis "
                    f"{self.basis} keeps a fixed random or least basis (use --basis top)"
                )
            if self.adapt == "local" and self.probe_method == "sketch":
                raise PSSError(
                    "field 'probe_method': a local basis measures each state by 'fd' or "
                    "'jacobian', not 'sketch'"
                )
            if (
                self.adapt == "reprobe"
                and self.sac_image_encoder == "base"
                and (self.visual_base or self.camera is not None)
            ):
                raise PSSError(
                    "field 'adapt': a re-probe decodes the replay's observations, and with "
                    "--sac-image-encoder base the replay holds features, not frames (use "
                    "--sac-image-encoder sac or another adapt)"
                )
        if self.obs_map is not None and self.server is None:
            raise PSSError("field 'obs_map' maps a served policy's request; it needs --server")
        self.sac.validate()

    @property
    def gradient_steps_per_vector_step(self) -> float:
        """SAC gradient steps owed per vector step of ``n_envs`` transitions, in either reading
        of the update ratio (docs/learning.md)."""
        if self.updates_per_transition is not None:
            return self.updates_per_transition * self.n_envs
        return self.updates_per_vector_step

    @property
    def gradient_steps_per_transition(self) -> float:
        """The same rate per collected transition (what a robot's training block owes)."""
        return self.gradient_steps_per_vector_step / self.n_envs

    def env_options(self) -> dict:
        """What the task's envs are made with beyond the task (``make_env``'s keywords)."""
        if self.camera is None:
            return {}
        return {"camera": self.camera, "image_size": self.image_size}

    def resolved_dir(self) -> Path:
        return (
            Path(self.run_dir)
            if self.run_dir is not None
            else Path("runs") / f"{self.name}-s{self.seed}"
        )
