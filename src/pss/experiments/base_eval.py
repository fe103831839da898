"""One evaluation of the frozen base for all the runs of a sweep that would repeat it.

A run with ``eval_base`` scores the frozen base, with prior noise, on its first evaluation's
episodes (``runner.eval_seeds(cfg, 0)``). Those seeds depend on the run's seed only, so PSS and
full latent (or k = 4, 8, 16, or top/random/least) with the same seed evaluate the same policy on
the same episodes and get the same result: on RoboMimic Can the pairs of seeds 0 and 1 each
wrote two identical ``base_eval.json`` (26 / 50 and 19 / 50 successes, the same mean episode
length), about 900 s apiece on this machine. A sweep gives its runs one folder,
``<sweep>/base-evals``; the first run to need an evaluation computes it under a lock and
publishes it there, and every other run with the same key waits for it and copies it.

The key is a digest of everything the evaluation reads: the task, the checkpoint (its hash and
its description: family, NFE, horizon, sampler), the normalization, the number of episodes, the
evaluation workers, the seed, the device and threads (floating-point results may differ across
them), and the code: a digest of the installed ``pss`` sources (so an uncommitted edit counts)
and the versions of the libraries that simulate and sample. A field outside the key cannot
change the base's evaluation, so learning settings (mode, k, basis, SAC) share one evaluation.
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import json
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from pss.errors import PSSError
from pss.learning.config import TrainConfig
from pss.utils.common import read_json, write_json

_LIBRARIES = ("torch", "numpy", "mujoco", "robosuite", "gymnasium", "gymnasium-robotics")


@functools.cache
def code_digest() -> str:
    """A digest of this ``pss`` package's Python sources and of the installed versions of the
    libraries an evaluation runs on (``_LIBRARIES``; an absent one counts as absent)."""
    import pss

    h = hashlib.sha256()
    root = Path(pss.__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    for lib in _LIBRARIES:
        try:
            version = metadata.version(lib)
        except metadata.PackageNotFoundError:
            version = "absent"
        h.update(f"{lib}={version}\0".encode())
    return h.hexdigest()[:16]


def device_name(device: str) -> str:
    """``device`` with the accelerator's model (``cuda:0 NVIDIA H100 80GB HBM3``): two GPUs of
    different models may round differently."""
    import torch

    if device.startswith("cuda") and torch.cuda.is_available():
        return f"{device} {torch.cuda.get_device_name(torch.device(device))}"
    return device


def base_eval_key(
    cfg: TrainConfig, record: dict[str, Any], normalization_digest: str, device: str
) -> str:
    """A 16-hex-digit digest of what the frozen base's evaluation in run ``cfg`` depends on.

    ``record`` is the run's ``config.json`` content (:func:`pss.learning.run_folder.config_record`),
    ``normalization_digest`` the digest of the normalization the run uses (``""`` for none),
    ``device`` the resolved torch device (``"cpu"``, ``"cuda:0"``).
    """
    what = {
        "task": cfg.task,
        "checkpoint_hash": record.get("checkpoint_hash"),
        "generator": record.get("generator"),
        "normalization": normalization_digest,
        "episodes": cfg.eval_episodes,
        "eval_workers": min(cfg.eval_n_envs, cfg.eval_episodes),
        "seed": cfg.seed,
        "device": device_name(device),
        "threads": cfg.threads,
        "pss_version": record.get("pss_version"),
        "code": code_digest(),
    }
    blob = json.dumps(what, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


class SharedBaseEval:
    """The published evaluation of ``key`` in ``folder``, held under an exclusive lock.

    ``with SharedBaseEval(folder, key) as shared``: ``shared.result`` is the evaluation another run
    published (a dict as ``base_eval.json`` holds it), or ``None``; then the caller evaluates and
    calls ``shared.publish``. A run that arrives while another computes the same key blocks on the
    lock until it is done. ``folder=None`` shares nothing (a run outside a sweep). The lock is an
    ``fcntl`` lock, released however its process ends, so a killed run leaves the next one free
    to compute; a published file that cannot be read is computed again.
    """

    def __init__(self, folder: Path | None, key: str) -> None:
        self.dir = None if folder is None else Path(folder) / key
        self.result: dict[str, Any] | None = None
        self._lock = None

    def __enter__(self) -> SharedBaseEval:
        if self.dir is None:
            return self
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.dir / ".lock", "a")
        try:
            try:
                fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                print(
                    f"pss: waiting for another run of the sweep to finish evaluating the frozen "
                    f"base ({self.dir})",
                    file=sys.stderr,
                    flush=True,
                )
                fcntl.flock(self._lock, fcntl.LOCK_EX)  # until that run publishes or dies
            self.result = self._published()
        except BaseException:  # a stop while waiting: leave no open lock file behind
            self._release()
            raise
        return self

    def _published(self) -> dict[str, Any] | None:
        path = self.dir / "base_eval.json"
        if not path.exists():
            return None
        try:
            found = read_json(path, "shared base evaluation")
        except PSSError:
            return None  # damaged (a disk that filled mid-write): evaluate again
        return found if isinstance(found, dict) and "success_rate" in found else None

    def pending(self) -> bool:
        """Whether a run entering now would evaluate (nothing published yet); no lock taken."""
        return self.dir is None or self._published() is None

    def publish(self, result: dict[str, Any], computed_in: str) -> dict[str, Any]:
        """Record ``result`` (evaluated by the run ``computed_in``) for the runs that follow;
        returns it with ``computed_in`` added, the form each run's ``base_eval.json`` holds."""
        self.result = {**result, "computed_in": computed_in}
        if self.dir is not None:
            write_json(self.dir / "base_eval.json", self.result)
        return self.result

    def __exit__(self, *exc: object) -> None:
        self._release()

    def _release(self) -> None:
        if self._lock is not None:
            # unlock before closing: env workers forked during the evaluation share this open
            # file, and a lock held by any copy of it would outlive the close
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()
            self._lock = None
