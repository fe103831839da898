"""Behaviour-cloning pretraining of a frozen base (``pss pretrain``), paper Table I settings.

AdamW (lr 1e-4, weight decay 1e-6), batch 256, linear warm-up over 100 optimizer steps then
cosine decay to ``min_lr``, EMA 0.995 of the weights, 3000 epochs; the checkpoint is selected by
open-loop action MSE on the validation split (the paper picked epochs 2500 / 3000 that way).

Output folder::

    config.json        resolved config, dataset hash, package version, git revision
    metrics.jsonl      one line per epoch (train loss, lr) and per validation (val_mse)
    tb/                TensorBoard events
    state.pt           everything needed to resume (model, EMA, optimizer, scheduler, epoch)
    last.pt / best.pt  EMA generators in PSS's checkpoint format (best = lowest val MSE)
    checkpoints/epoch_XXXX.pt   periodic snapshots
    normalization.npz  the dataset statistics (DPPO layout)

Every epoch draws its shuffle and noise from a generator seeded by ``(seed, epoch)`` and state is
saved at epoch boundaries, so a run killed and restarted with the same command continues exactly.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch

import pss
from pss.data.npz import Dataset, WindowBatches, load_dataset
from pss.errors import PSSError
from pss.generators.checkpoint import make_generator, save_generator
from pss.generators.config import (
    BackboneConfig,
    Family,
    GeneratorConfig,
    SamplerConfig,
    VisionConfig,
    architecture,
)
from pss.generators.policy import MLPGenerator
from pss.generators.vision import shift_images
from pss.utils.checkpoint import atomic_torch_save, safe_torch_load
from pss.utils.common import (
    JsonlLog,
    derive_seed,
    git_revision,
    progress_bar,
    read_json,
    resolve_device,
    write_json,
)
from pss.utils.fields import OPERATIONAL, differing_fields, operational, ranged
from pss.utils.folders import FolderChanges, RunLock
from pss.utils.paths import check_output_dir

BUDGET_FIELDS = frozenset({"epochs"})
"""May grow on resume (like a training run's total_env_steps); the operational fields of
:class:`PretrainConfig` may change too (docs/run-folder.md#resuming)."""


@dataclass
class PretrainConfig:
    """Train a diffusion or flow base on a DPPO-format dataset (train.npz [+ val.npz, normalization.npz])."""

    data: Path = dataclasses.field(metadata={OPERATIONAL: True})
    """Dataset folder holding train.npz (and optionally val.npz, normalization.npz). Its place
    may change on resume; its contents may not (they are hashed)."""
    out: Path = dataclasses.field(metadata={OPERATIONAL: True})
    """Output folder; rerunning the same command resumes from its state.pt."""
    family: Family = "diffusion"
    """Generator family: diffusion (DDPM epsilon + DDIM) or flow (linear path + Euler)."""
    arch: str = "lift"
    """Backbone: lift / can (td 16, 512x3), square (td 32, 1024x3, cond [512, 64]), small (256x3)."""
    horizon: ranged(int, ge=1) = 4
    """Action-chunk length H."""
    denoising_steps: ranged(int | None, ge=1) = None
    """DDPM steps T (default: the architecture's, 20 or 100)."""
    ddim_steps: ranged(int, ge=1) = 8
    """Diffusion sampler steps (NFE)."""
    flow_steps: ranged(int, ge=1) = 8
    """Flow Euler steps (NFE)."""
    epochs: ranged(int, ge=1) = 3000
    """Passes over all training windows. May grow on resume; the cosine learning-rate schedule
    is then stretched to the new length from the current step on."""
    batch_size: ranged(int, ge=1) = 256
    lr: ranged(float, gt=0) = 1e-4
    weight_decay: ranged(float, ge=0) = 1e-6
    warmup_steps: ranged(int, ge=0) = 100
    """Linear learning-rate warm-up, in optimizer steps; cosine decay afterwards."""
    min_lr: ranged(float, ge=0) = 1e-5
    """Learning rate at the end of the cosine decay."""
    ema_decay: ranged(float, ge=0, lt=1) = 0.995
    val_split: ranged(float, ge=0, lt=1) = 0.1
    """Fraction of trajectories held out when the folder has no val.npz."""
    val_every: ranged(int, ge=1) = operational(50)
    """Epochs between open-loop validations (and the final epoch)."""
    val_windows: ranged(int, ge=1) = 2048
    """Validation windows decoded per validation (evenly spaced, fixed noise)."""
    save_every: ranged(int, ge=1) = operational(25)
    """Epochs between resumable state saves."""
    snapshot_every: ranged(int, ge=0) = operational(500)
    """Epochs between kept snapshots in checkpoints/ (0 = none)."""
    seed: int = 0
    device: str = operational("auto")
    """auto, cpu, cuda or cuda:N."""
    task: str = ""
    """Task the data came from (recorded in the checkpoint; eval refuses a mismatched task)."""
    progress: bool = operational(True)
    """Show a progress bar."""
    camera: str | None = None
    """Train a visual base: it reads this camera's frames (the data folder's images.npz, from
    `pss demos --camera`) and --state-indices of the state, never the rest (docs/visual.md)."""
    state_indices: tuple[int, ...] | None = None
    """With --camera: the state entries the visual base reads beside the frame (default: the
    task's proprioception, the robot's own state and the goal; an empty list reads none)."""
    image_shift: ranged(int, ge=0) = 4
    """With --camera: random-shift augmentation of the training frames, in pixels (0: none)."""


def vision_config(cfg: PretrainConfig, image_size: int, obs_dim: int) -> VisionConfig | None:
    """The image encoder of a visual base (``cfg.camera``), or None for a state base."""
    if cfg.camera is None:
        return None
    indices = cfg.state_indices
    if indices is None:
        if not cfg.task:
            raise PSSError(
                "field 'state_indices': a visual base without --task must name the state "
                "entries it reads (--state-indices, or an empty list for none)"
            )
        from pss.tasks import task_spec

        indices = task_spec(cfg.task).proprioception
    bad = [i for i in indices if not 0 <= int(i) < obs_dim]
    if bad or len(set(indices)) != len(indices):
        raise PSSError(
            f"field 'state_indices' must be distinct entries of the {obs_dim}-wide state, got "
            f"{list(indices)}"
        )
    return VisionConfig(
        camera=cfg.camera, image_size=image_size, state_indices=tuple(int(i) for i in indices)
    )


def generator_config(
    cfg: PretrainConfig, obs_dim: int, action_dim: int, image_size: int | None = None
) -> GeneratorConfig:
    """Resolve the architecture name and overrides into a :class:`GeneratorConfig`
    (``image_size``: the frames' side, for a visual base)."""
    arch = architecture(cfg.arch)
    t = cfg.denoising_steps or arch["denoising_steps"]
    return GeneratorConfig(
        family=cfg.family,
        backbone=BackboneConfig(
            obs_dim=obs_dim,
            horizon=cfg.horizon,
            action_dim=action_dim,
            time_dim=arch["time_dim"],
            mlp_dims=tuple(arch["mlp_dims"]),
            cond_mlp_dims=tuple(arch["cond_mlp_dims"]),
        ),
        sampler=SamplerConfig(
            denoising_steps=t, ddim_steps=cfg.ddim_steps, flow_steps=cfg.flow_steps
        ),
        vision=vision_config(cfg, image_size or 0, obs_dim),
    )


def _validate(cfg: PretrainConfig) -> None:
    checks = [
        ("epochs", cfg.epochs >= 1, "an integer >= 1"),
        ("batch_size", cfg.batch_size >= 1, "an integer >= 1"),
        ("horizon", cfg.horizon >= 1, "an integer >= 1"),
        ("lr", cfg.lr > 0, "a positive number"),
        ("min_lr", 0 <= cfg.min_lr <= cfg.lr, "a number in [0, lr]"),
        ("ema_decay", 0 <= cfg.ema_decay < 1, "a number in [0, 1)"),
        ("val_every", cfg.val_every >= 1, "an integer >= 1"),
        ("save_every", cfg.save_every >= 1, "an integer >= 1"),
        ("warmup_steps", cfg.warmup_steps >= 0, "an integer >= 0"),
    ]
    for name, ok, expected in checks:
        if not ok:
            raise PSSError(f"field '{name}' must be {expected}, got {getattr(cfg, name)!r}")
    check_output_dir(cfg.out, "out")


def lr_factor(step: int, warmup: int, total: int, min_ratio: float) -> float:
    """Multiplier of the base lr at optimizer step ``step``: linear warm-up, then cosine."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    span = max(1, total - warmup)
    progress = min(1.0, (step - warmup) / span)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def _config_record(cfg: PretrainConfig, gcfg: GeneratorConfig, ds: Dataset) -> dict:
    return {
        "pretrain": {
            k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()
        },
        "generator": gcfg.to_dict(),
        "dataset": {
            "source": ds.source,
            "hash": ds.content_hash,
            "train_trajectories": ds.train.n_traj,
            "train_steps": ds.train.n_steps,
            "val_trajectories": ds.val.n_traj,
            "val_from": ds.val_from,
        },
        "pss_version": pss.__version__,
        "git_revision": git_revision(),
    }


def _check_resumable(saved: dict, now: dict) -> None:
    import json

    from pss.utils.common import dumps

    now = json.loads(dumps(now))  # compare in JSON form (tuples become lists)
    a, b = saved.get("pretrain", {}), now["pretrain"]
    # a field added since the run began takes its default, as a training run's does
    defaults = {
        f.name: f.default
        for f in dataclasses.fields(PretrainConfig)
        if f.default is not dataclasses.MISSING
    }
    a = {**json.loads(dumps(defaults)), **a}
    # the run-folder rule: operational fields and the budget may change, nothing else
    diff = sorted(differing_fields(a, b, PretrainConfig, BUDGET_FIELDS))
    if saved.get("dataset", {}).get("hash") != now["dataset"]["hash"]:
        diff.append("dataset contents")
    if diff:
        raise PSSError(
            f"output folder already holds a run with different {diff}; "
            "use a new --out or delete the folder to start over"
        )


class _EMA:
    """Exponential moving average of a network's floating tensors (paper: decay 0.995)."""

    def __init__(self, net: torch.nn.Module, decay: float) -> None:
        self.net = copy.deepcopy(net).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.decay = decay

    @torch.no_grad()
    def update(self, net: torch.nn.Module) -> None:
        src = [p.detach() for p in net.parameters()]
        dst = list(self.net.parameters())
        torch._foreach_lerp_(dst, src, 1.0 - self.decay)


def pretrain(cfg: PretrainConfig) -> Path:
    """Run (or resume) pretraining; returns the path of the selected (best) checkpoint."""
    _validate(cfg)
    device = resolve_device(cfg.device)
    ds = load_dataset(cfg.data, cfg.val_split, cfg.seed, camera=cfg.camera)
    if cfg.task:
        from pss.tasks import task_spec

        spec = task_spec(cfg.task)
        if (ds.obs_dim, ds.action_dim) != (spec.obs_dim, spec.action_dim):
            raise PSSError(
                f"dataset '{cfg.data}' has obs/action dims {ds.obs_dim}/{ds.action_dim}, but task "
                f"'{spec.name}' needs {spec.obs_dim}/{spec.action_dim}"
            )
    size = None if ds.train.images is None else int(ds.train.images.shape[1])
    gcfg = generator_config(cfg, ds.obs_dim, ds.action_dim, size)
    out = Path(cfg.out)
    changes = FolderChanges(out)  # a refusal before the first epoch leaves the folder as it was
    out.mkdir(parents=True, exist_ok=True)
    try:
        lock = RunLock(out)  # one writer at a time, as for a training run
    except PSSError:
        if not changes.existed:
            changes.undo()
        raise
    try:
        with changes:
            return _pretrain(cfg, ds, gcfg, device, out, changes.commit)
    finally:
        lock.release()


def _pretrain(cfg: PretrainConfig, ds, gcfg, device, out: Path, started) -> Path:
    """:func:`pretrain` in its locked folder: the resume check, the state, the epochs.
    ``started()`` is called once the state is loaded: from there a failure is not a refusal."""
    record = _config_record(cfg, gcfg, ds)
    state_path = out / "state.pt"
    if state_path.exists() and (out / "config.json").exists():
        _check_resumable(read_json(out / "config.json"), record)
    write_json(out / "config.json", record)
    ds.normalization.save(out / "normalization.npz")

    vision = gcfg.vision
    feature = None if vision is None else vision.feature
    train = WindowBatches(ds.train, cfg.horizon, device, feature)
    val = WindowBatches(ds.val, cfg.horizon, device, feature)
    if len(train) == 0:
        raise PSSError(
            f"dataset '{cfg.data}' has no trajectory of at least horizon={cfg.horizon} steps"
        )

    # initial weights from the run's seed, without seeding torch's global stream
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(derive_seed(cfg.seed, "pretrain-init"))
        model: MLPGenerator = make_generator(gcfg, device=device)
    net = model.network.train()
    ema = _EMA(net, cfg.ema_decay)
    ema_gen = make_generator(gcfg, normalization=ds.normalization, device=device)
    ema_gen.network = ema.net
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(len(train) / cfg.batch_size)
    total = steps_per_epoch * cfg.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: lr_factor(s, cfg.warmup_steps, total, cfg.min_lr / cfg.lr)
    )

    start_epoch, step, best_val, best_epoch = 0, 0, math.inf, -1
    if state_path.exists():
        st = safe_torch_load(state_path, "pretraining state", device)
        net.load_state_dict(st["model"])
        ema.net.load_state_dict(st["ema"])
        opt.load_state_dict(st["optimizer"])
        sched.load_state_dict(st["scheduler"])
        start_epoch, step = st["epoch"], st["step"]
        best_val, best_epoch = st["best_val"], st["best_epoch"]
    started()

    # Fixed validation windows and noise, so val MSE is comparable across epochs.
    n_val = min(len(val), cfg.val_windows)
    val_idx = (
        torch.linspace(0, max(len(val) - 1, 0), n_val, device=device).round().long()
        if n_val
        else None
    )
    g = torch.Generator().manual_seed(derive_seed(cfg.seed, "pretrain-val-noise"))
    val_noise = torch.randn(n_val, gcfg.backbone.noise_dim, generator=g).to(device)

    log = JsonlLog(out / "metrics.jsonl")
    log.truncate("epoch", start_epoch)
    from torch.utils.tensorboard import SummaryWriter

    tb = SummaryWriter(str(out / "tb"))
    base_meta = {
        "task": cfg.task,
        "dataset": ds.source,
        "dataset_hash": ds.content_hash,
        "train_trajectories": ds.train.n_traj,
        "pss_version": pss.__version__,
    }
    if cfg.task:
        from pss.tasks import task_spec

        features = task_spec(cfg.task).observation_spec
        if vision is not None:  # the task's features and the frame after them
            features = features.with_camera(vision.camera, vision.image_size)
        if not features.is_state:  # named features: the base reads them concatenated so
            base_meta["observation_spec"] = features.to_json()

    def save_state(epoch: int) -> None:
        atomic_torch_save(
            {
                "model": net.state_dict(),
                "ema": ema.net.state_dict(),
                "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(),
                "epoch": epoch,
                "step": step,
                "best_val": best_val,
                "best_epoch": best_epoch,
            },
            state_path,
        )

    def meta(epoch: int, extra: dict) -> dict:
        return {
            **base_meta,
            "epoch": epoch,
            "optimizer_steps": step,
            "epochs_planned": cfg.epochs,
            **extra,
        }

    bar = progress_bar(
        total=cfg.epochs,
        initial=start_epoch,
        desc=f"pretrain {cfg.family}",
        unit="epoch",
        disable=not cfg.progress,
    )
    last_loss = float("nan")
    val_mse = float("nan")
    t0 = time.time()
    steps_at_t0 = step
    try:
        for epoch in range(start_epoch, cfg.epochs):
            gen_cpu = torch.Generator().manual_seed(derive_seed(cfg.seed, "pretrain-order", epoch))
            gen_dev = torch.Generator(device=device).manual_seed(
                derive_seed(cfg.seed, "pretrain-noise", epoch)
            )
            perm = torch.randperm(len(train), generator=gen_cpu).to(device)
            loss_sum = 0.0
            for b in range(steps_per_epoch):
                obs, act = train.get(perm[b * cfg.batch_size : (b + 1) * cfg.batch_size])
                if feature is not None:  # a fresh random shift of every frame, every epoch
                    obs = {**obs, feature: shift_images(obs[feature], cfg.image_shift, gen_dev)}
                loss = model.loss(act, obs, generator=gen_dev)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                ema.update(net)
                step += 1
                loss_sum += float(loss.detach())
            last_loss = loss_sum / steps_per_epoch
            done = epoch + 1
            lr = opt.param_groups[0]["lr"]
            log.write(event="train", epoch=done, step=step, loss=last_loss, lr=lr)
            tb.add_scalar("train/loss", last_loss, done)
            tb.add_scalar("train/lr", lr, done)
            is_last = done == cfg.epochs
            if n_val and (done % cfg.val_every == 0 or is_last):
                obs_v, act_v = val.get(val_idx)
                pred = ema_gen.decode(obs_v, val_noise)
                val_mse = float(((pred - act_v) ** 2).mean())
                log.write(event="val", epoch=done, step=step, val_mse=val_mse)
                tb.add_scalar("val/action_mse", val_mse, done)
                if val_mse < best_val:
                    best_val, best_epoch = val_mse, done
                    save_generator(
                        ema_gen,
                        out / "best.pt",
                        meta(done, {"val_mse": val_mse, "train_loss": last_loss}),
                    )
            if done % cfg.save_every == 0 or is_last:
                save_generator(
                    ema_gen,
                    out / "last.pt",
                    meta(done, {"val_mse": val_mse, "train_loss": last_loss}),
                )
                save_state(done)
            if cfg.snapshot_every and done % cfg.snapshot_every == 0:
                save_generator(
                    ema_gen,
                    out / "checkpoints" / f"epoch_{done:05d}.pt",
                    meta(done, {"val_mse": val_mse}),
                )
            elapsed = max(time.time() - t0, 1e-9)
            bar.set_postfix(
                loss=f"{last_loss:.4f}",
                val_mse=f"{val_mse:.4f}",
                steps_s=f"{(step - steps_at_t0) / elapsed:.0f}",
            )
            bar.update(1)
    finally:
        bar.close()
        tb.close()
    if not n_val:
        # No validation data: the last checkpoint is the selected one.
        save_generator(
            ema_gen,
            out / "best.pt",
            meta(
                cfg.epochs,
                {
                    "val_mse": None,
                    "train_loss": last_loss,
                    "selected_by": "last (no validation data)",
                },
            ),
        )
    write_json(
        out / "summary.json",
        {
            "epochs": cfg.epochs,
            "optimizer_steps": step,
            "final_train_loss": last_loss,
            "best_val_mse": None if not n_val else best_val,
            "best_epoch": best_epoch if n_val else cfg.epochs,
            "wall_s_this_session": time.time() - t0,
        },
    )
    return out / "best.pt"


def run_pretrain_command(cfg: PretrainConfig) -> None:
    """``pss pretrain``: train, then name the best checkpoint."""
    print(f"best checkpoint: {pretrain(cfg)}")
