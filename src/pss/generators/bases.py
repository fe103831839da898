"""Loading a frozen base for a task, with the checks every command shares."""

from __future__ import annotations

from pathlib import Path

import torch

from pss.errors import PSSError
from pss.generators.base import bind_observation_spec
from pss.generators.checkpoint import load_generator
from pss.generators.policy import MLPGenerator
from pss.generators.zoo import builtin_checkpoint
from pss.tasks import task_spec


def load_frozen_base(
    task: str | None,
    checkpoint: str | Path | None = None,
    family: str = "diffusion",
    normalization: str | Path | None = None,
    device: str | torch.device = "cpu",
    visual: bool = False,
    horizon: int | None = None,
) -> tuple[MLPGenerator, Path, str]:
    """``(generator, checkpoint path, task name)``.

    Without ``checkpoint`` the built-in base of ``task`` and ``family`` is used (its visual
    base with ``visual``, its long-chunk base with ``horizon``); without ``task``
    the task recorded in the checkpoint. Refuses a checkpoint trained for another task, one whose
    observation/action widths do not fit the task, and one without normalization statistics.
    """
    if checkpoint is None and task is None:
        raise PSSError("give --checkpoint CK and/or --task T (the built-in base of T is used)")
    ck = (
        Path(checkpoint)
        if checkpoint is not None
        else builtin_checkpoint(task_spec(task).bases_of, family, visual, horizon)
    )  # type: ignore[arg-type]
    gen = load_generator(ck, device, normalization=normalization)
    trained = gen.metadata.get("task") or None
    if task is None and trained is None:
        raise PSSError(f"checkpoint '{ck}' does not record its task; pass --task")
    spec = task_spec(task or trained)  # type: ignore[arg-type]
    name = spec.name
    # a base for your own env (spec.factory) was trained under some other name: its widths and
    # features are what is checked
    if trained and spec.factory is None and task_spec(trained).name not in (name, spec.bases_of):
        raise PSSError(f"checkpoint '{ck}' was trained for task '{trained}', not '{name}'")
    if (gen.obs_dim, gen.action_dim) != (spec.obs_dim, spec.action_dim):
        raise PSSError(
            f"checkpoint '{ck}' has obs/action dims {gen.obs_dim}/{gen.action_dim}, but task '{name}' "
            f"needs {spec.obs_dim}/{spec.action_dim}"
        )
    if gen.normalization is None:
        raise PSSError(f"checkpoint '{ck}' has no normalization statistics; pass --normalization")
    bind_observation_spec(gen, spec.observation_spec, f"checkpoint '{ck}'")
    return gen, ck, name
