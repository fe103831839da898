"""``pss convert-robomimic``: a RoboMimic HDF5 file -> DPPO's ``train.npz`` / ``val.npz`` /
``normalization.npz`` (the pipeline of DPPO's ``process_robomimic_dataset.py``, with statistics
accumulated from +/-inf instead of 0).

Expected layout (robomimic's)::

    data/                      attrs: env_args (JSON with env_name)
    data/demo_<i>/obs/<key>    robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object
    data/demo_<i>/actions      [T, 7]
    data/demo_<i>/rewards      [T]         (zeros when absent)
    data/demo_<i>/dones        [T]         (optional)
    mask/train, mask/valid     demo names  (optional; --use-mask holds mask/valid out as val.npz)

Demos are taken in increasing index order; observations are concatenated in RoboMimic's order.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from pss.data.normalization import Normalization
from pss.data.npz import DatasetError, Trajectories, save_npz, split_trajectories
from pss.tasks import task_spec
from pss.utils.fields import ranged
from pss.utils.paths import check_output_dir

OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")


@dataclass
class ConvertConfig:
    """Convert a RoboMimic low-dim HDF5 file (e.g. lift/mh/low_dim_v141.hdf5) to DPPO's npz layout."""

    file: tyro.conf.Positional[Path]
    """The robomimic HDF5 file."""
    task: str
    """Task it belongs to (lift, can, square or the robomimic-* names)."""
    out: Path
    """Output folder for train.npz, val.npz (when split) and normalization.npz."""
    val_split: ranged(float, ge=0, lt=1) = 0.0
    """Fraction of demos held out as val.npz (DPPO's pipeline: 0, every demo trains)."""
    use_mask: bool = False
    """Hold out the file's mask/valid demos as val.npz (off by default: DPPO, and the paper,
    train on all 300 MH demos; the mask would move about 30 of them out of training)."""
    max_episodes: ranged(int, ge=0) = 0
    """Keep only the first N demos (0 = all)."""
    seed: int = 0


def _demo_index(name: str) -> int:
    try:
        return int(name.split("_")[-1])
    except ValueError:
        raise DatasetError(f"group 'data/{name}' is not named demo_<index>") from None


def convert_robomimic(cfg: ConvertConfig) -> dict:
    """Run the conversion; returns a summary (demos, transitions, mean length, files)."""
    try:
        import h5py
    except ImportError as e:  # pragma: no cover
        raise DatasetError("h5py is required to read robomimic files") from e
    spec = task_spec(cfg.task)
    check_output_dir(cfg.out, "out")  # before the file is read: a bad folder costs no work
    path = Path(cfg.file)
    if not path.is_file():
        raise DatasetError(f"robomimic file '{path}' does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"'{path}' is not a readable HDF5 file: {e}") from e
    try:
        with f:
            if "data" not in f:
                raise DatasetError(f"'{path}' has no 'data' group: not a robomimic dataset")
            env_args = f["data"].attrs.get("env_args")
            if env_args is not None:
                try:
                    env_name = json.loads(env_args).get("env_name")
                except (json.JSONDecodeError, AttributeError):
                    env_name = None
                if env_name and env_name != spec.sim_name:
                    raise DatasetError(
                        f"'{path}' was recorded in env '{env_name}', but task '{spec.name}' is '{spec.sim_name}'"
                    )
            demos = sorted(f["data"].keys(), key=_demo_index)
            if cfg.max_episodes > 0:
                demos = demos[: cfg.max_episodes]
            if not demos:
                raise DatasetError(f"'{path}' holds no demonstrations under 'data/'")
            missing = []
            for d in demos:
                g = f["data"][d]
                for k in OBS_KEYS:
                    if f"obs/{k}" not in g:
                        missing.append(f"data/{d}/obs/{k}")
                if "actions" not in g:
                    missing.append(f"data/{d}/actions")
            if missing:
                more = f" (and {len(missing) - 5} more)" if len(missing) > 5 else ""
                raise DatasetError(
                    f"'{path}' lacks required dataset(s): {', '.join(missing[:5])}{more}"
                )
            eps = []
            for d in demos:
                g = f["data"][d]
                obs = np.concatenate(
                    [
                        np.asarray(g[f"obs/{k}"], np.float64).reshape(len(g["actions"]), -1)
                        for k in OBS_KEYS
                    ],
                    axis=1,
                )
                act = np.asarray(g["actions"], np.float64)
                if obs.shape[0] != act.shape[0]:
                    raise DatasetError(
                        f"'{path}': data/{d} has {obs.shape[0]} observations but {act.shape[0]} actions"
                    )
                rew = (
                    np.asarray(g["rewards"], np.float32)
                    if "rewards" in g
                    else np.zeros(len(act), np.float32)
                )
                eps.append((d, obs, act, rew))
            valid = None
            if cfg.use_mask and "mask" in f and "valid" in f["mask"]:
                valid = {
                    x.decode() if isinstance(x, bytes) else str(x)
                    for x in np.asarray(f["mask/valid"])
                }
    except DatasetError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as e:
        # h5py reports a damaged file as any of these, at whichever read hits the damage
        raise DatasetError(
            f"'{path}' is damaged ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
            "expected a complete robomimic HDF5 file"
        ) from None
    obs_dim, act_dim = eps[0][1].shape[1], eps[0][2].shape[1]
    if (obs_dim, act_dim) != (spec.obs_dim, spec.action_dim):
        raise DatasetError(
            f"'{path}' has obs/action dims {obs_dim}/{act_dim}, but task '{spec.name}' needs "
            f"{spec.obs_dim}/{spec.action_dim}"
        )
    raw = Trajectories(
        np.concatenate([e[1] for e in eps]),
        np.concatenate([e[2] for e in eps]),
        np.concatenate([e[3] for e in eps]),
        np.zeros(sum(len(e[2]) for e in eps), bool),
        np.array([len(e[2]) for e in eps], np.int64),
    )
    norm = Normalization.from_data(raw.states, raw.actions)
    norm.check_action_range(f"'{path}'")
    normed = Trajectories(
        norm.normalize_obs(raw.states),
        norm.normalize_action(raw.actions),
        raw.rewards,
        raw.terminals,
        raw.traj_lengths,
    )
    if valid is not None:
        va = np.array([i for i, e in enumerate(eps) if e[0] in valid], np.int64)
        tr = np.array([i for i, e in enumerate(eps) if e[0] not in valid], np.int64)
    elif cfg.val_split > 0:
        tr, va = split_trajectories(len(eps), cfg.val_split, cfg.seed)
    else:
        tr, va = np.arange(len(eps)), np.zeros(0, np.int64)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    save_npz(out / "train.npz", normed.select(tr))
    files = ["train.npz", "normalization.npz"]
    if len(va):
        save_npz(out / "val.npz", normed.select(va))
        files.insert(1, "val.npz")
    norm.save(out / "normalization.npz")
    return {
        "task": spec.name,
        "source": str(path),
        "demonstrations": len(eps),
        "train_demos": int(len(tr)),
        "val_demos": int(len(va)),
        "transitions": int(raw.n_steps),
        "mean_length": float(raw.traj_lengths.mean()),
        "files": [str(out / x) for x in files],
    }


def run_convert_command(cfg: ConvertConfig) -> None:
    """``pss convert-robomimic``: convert, then print the summary as JSON."""
    from pss.utils.common import dumps

    print(dumps(convert_robomimic(cfg)))
