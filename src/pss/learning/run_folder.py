"""A run folder's records: the resolved configuration, the resume check, the lock that keeps a
second writer out, and ``evals.csv`` (docs/run-folder.md).

Order of work when a run starts (``pss train``, ``pss robot train``): validate the config, take
the folder's lock, compare with the ``config.json`` already there (a refused resume changes
nothing on disk), and only then write. Which fields may differ on resume is decided by one
marker (:mod:`pss.utils.fields`): operational fields may, every other field refuses, and the
budget (``total_env_steps``, ``episodes``) may grow.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import pss
from pss.errors import PSSError
from pss.learning.config import TrainConfig
from pss.rl.encoders import ImageEncoderConfig
from pss.rl.sac import SACConfig
from pss.utils.common import dumps, git_revision, read_json
from pss.utils.fields import differing_fields

EVAL_FIELDS = [
    "env_steps",
    "success_rate",
    "n_episodes",
    "ci_low",
    "ci_high",
    "wall_s",
    "mean_length",
]
BUDGET_FIELDS = frozenset({"total_env_steps"})
"""Fields a resume may change although they are not operational: the budget may grow."""


# ---------------------------------------------------------------------------------- lock
# ---------------------------------------------------------------------------------- config
def train_record(cfg: TrainConfig) -> dict[str, Any]:
    """``cfg`` in the JSON form ``config.json`` keeps (paths as strings)."""
    return json.loads(dumps(dataclasses.asdict(cfg)))


def config_record(
    cfg: TrainConfig, checkpoint: Path | None, gen: Any, **extra: Any
) -> dict[str, Any]:
    """What ``config.json`` holds: the resolved config, the base (``checkpoint`` is ``None`` for
    a served one), versions, the command."""
    argv = sys.argv[1:]
    return {
        "train": train_record(cfg),
        **extra,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "checkpoint_hash": gen.metadata.get("checkpoint_hash"),
        "generator": gen.describe() if hasattr(gen, "describe") else {},
        "pss_version": pss.__version__,
        "git_revision": git_revision(),
        "command": "pss " + " ".join(argv) if argv[:1] in (["train"], ["robot"]) else None,
    }


def config_from_record(rec: dict[str, Any], run_dir: Path | None = None) -> TrainConfig:
    """A :class:`TrainConfig` from its JSON form (``config.json``'s ``train``, a sweep entry)."""
    if not isinstance(rec, dict):
        raise PSSError(f"a run configuration must be a JSON object, got {type(rec).__name__}")
    rec = dict(rec)
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(rec) - known)
    if unknown:
        raise PSSError(f"a run configuration has fields this PSS does not know: {unknown}")
    sac_rec = dict(rec.get("sac") or {})
    sac_known = {f.name for f in dataclasses.fields(SACConfig)}
    if set(sac_rec) - sac_known:
        raise PSSError(
            f"a run configuration has sac fields this PSS does not know: {sorted(set(sac_rec) - sac_known)}"
        )
    if "hidden" in sac_rec:
        sac_rec["hidden"] = tuple(sac_rec["hidden"])
    try:
        if isinstance(sac_rec.get("image"), dict):
            image = dict(sac_rec["image"])
            if "strides" in image:
                image["strides"] = tuple(image["strides"])
            sac_rec["image"] = ImageEncoderConfig(**image)
        sac_cfg = SACConfig(**sac_rec)
        paths = {
            k: rec.get(k) and Path(rec[k]) for k in ("checkpoint", "normalization", "basis_file")
        }
        where = run_dir if run_dir is not None else rec.get("run_dir")
        return TrainConfig(**{**rec, **paths, "sac": sac_cfg, "run_dir": where and Path(where)})
    except TypeError as e:
        raise PSSError(f"a run configuration does not fit this PSS's TrainConfig: {e}") from None


def current_form(rec: dict[str, Any]) -> dict[str, Any]:
    """A recorded ``train`` configuration in the JSON form this PSS writes.

    Fields added to :class:`TrainConfig` or :class:`SACConfig` after the record was written take
    their defaults, so a run or sweep started by an older PSS still resumes; fields this PSS does
    not know are refused (:func:`config_from_record`).
    """
    d = train_record(config_from_record(rec))
    return {k: v for k, v in d.items() if k in rec or k not in ("run_dir", "progress")}


def learning_differences(a: dict[str, Any], b: dict[str, Any], *, resume: bool) -> list[str]:
    """Fields of two ``train`` records that change what is learned. ``resume``: the budget may
    grow, so ``total_env_steps`` does not count (a reused run must match it)."""
    return differing_fields(
        current_form(a), current_form(b), TrainConfig, BUDGET_FIELDS if resume else frozenset()
    )


def check_resume(saved: dict[str, Any], now: dict[str, Any], robot_cls: type | None = None) -> None:
    """Refuse to continue a run folder whose recorded run differs in what it learns.

    ``saved`` and ``now`` are ``config.json`` records; with ``robot_cls`` their ``robot`` parts
    (that dataclass in JSON form) are compared too, its operational fields and ``episodes`` left
    out.
    """
    if not isinstance(saved, dict) or "train" not in saved:
        raise PSSError("config.json of this folder holds no 'train' record; use a new --run-dir")
    diff = learning_differences(saved["train"], now["train"], resume=True)
    if robot_cls is not None:
        diff += [
            f"robot.{n}"
            for n in differing_fields(
                saved.get("robot", {}), now.get("robot", {}), robot_cls, frozenset({"episodes"})
            )
        ]
    if saved.get("checkpoint_hash") != now.get("checkpoint_hash"):
        diff.append("checkpoint contents")
    if diff:
        raise PSSError(
            f"run folder holds a run with different {diff}; use a new --run-dir (or delete it)"
        )


def load_run_config(run_dir: Path) -> TrainConfig:
    """The :class:`TrainConfig` recorded in a run folder's ``config.json``."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise PSSError(f"'{run_dir}' is not a training run folder (no config.json)")
    rec = read_json(run_dir / "config.json", "run configuration")
    if not isinstance(rec, dict) or "train" not in rec:
        raise PSSError(f"'{run_dir}/config.json' holds no 'train' record")
    cfg = config_from_record(rec["train"], run_dir)
    return dataclasses.replace(cfg, basis_file=None)


# ---------------------------------------------------------------------------------- evals.csv
class EvalLog:
    """``evals.csv``: one row per evaluation, appended; a checkpoint records how many rows it
    covers and a resume keeps exactly those (:meth:`truncate_rows`), so every evaluation step
    appears once however often the run was killed."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @property
    def rows(self) -> int:
        if not self.path.exists():
            return 0
        with open(self.path, newline="") as f:
            return max(0, sum(1 for r in csv.reader(f) if r) - 1)

    @property
    def lines(self) -> int:
        """Rows, as a checkpoint records them (:class:`~pss.learning.learner.TrackedLog`)."""
        return self.rows

    def truncate_lines(self, n: int) -> None:
        self.truncate_rows(n)

    def append(self, res: Any, env_steps: int, wall: float) -> None:
        """One row for an :class:`~pss.experiments.evaluate.EvalResult`-like ``res``."""
        new = not self.path.exists() or self.path.stat().st_size == 0
        with open(self.path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(EVAL_FIELDS)
            w.writerow(
                [
                    env_steps,
                    f"{res.success_rate:.6f}",
                    res.episodes,
                    f"{res.ci_low:.6f}",
                    f"{res.ci_high:.6f}",
                    f"{wall:.1f}",
                    f"{res.mean_length:.2f}",
                ]
            )

    def truncate_rows(self, n: int) -> None:
        """Keep the header and the first ``n`` rows (none: the file is removed)."""
        if not self.path.exists():
            return
        with open(self.path, newline="") as f:
            rows = [r for r in csv.reader(f) if r]
        if n <= 0:
            self.path.unlink()
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows(rows[: n + 1])
        os.replace(tmp, self.path)


def read_evals(path: str | Path) -> list[dict[str, str]]:
    """The rows of an ``evals.csv``, checked: the header must hold ``env_steps`` and
    ``success_rate`` with numbers in them, and a repeated evaluation step (a trace of an older
    resume) is dropped with a warning that names the file (the first row of a step is kept)."""
    path = Path(path)
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise PSSError(f"evaluation log '{path}' cannot be read ({type(e).__name__})") from None
    if rows and not {"env_steps", "success_rate"} <= set(rows[0]):
        raise PSSError(
            f"evaluation log '{path}' has columns {list(rows[0])}; expected {EVAL_FIELDS}"
        )
    out, seen, repeated = [], set(), []
    for i, r in enumerate(rows, start=2):
        try:
            step = int(r["env_steps"])
            rate = float(r["success_rate"])
        except (TypeError, ValueError):
            raise PSSError(
                f"evaluation log '{path}' line {i}: env_steps {r.get('env_steps')!r} and "
                f"success_rate {r.get('success_rate')!r} must be numbers"
            ) from None
        if not 0.0 <= rate <= 1.0:
            raise PSSError(
                f"evaluation log '{path}' line {i}: success_rate {rate} is outside [0, 1]"
            )
        if step in seen:
            repeated.append(step)
            continue
        seen.add(step)
        out.append(r)
    if repeated:
        warnings.warn(
            f"evaluation log '{path}' repeats evaluation step(s) {sorted(set(repeated))}; "
            "kept the first row of each",
            stacklevel=2,
        )
    return out
