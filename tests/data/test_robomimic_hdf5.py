"""robomimic HDF5 -> DPPO npz conversion, on small files written in robomimic's layout."""

import json

import h5py
import numpy as np
import pytest

from pss.cli import main
from pss.data.npz import DatasetError, load_npz
from pss.data.robomimic_hdf5 import ConvertConfig, convert_robomimic


def write_robomimic(path, n_demos=5, obj_dim=10, env_name="Lift", drop=None, mask=True, seed=0):
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": {}})
        names = []
        for i in range(n_demos):
            T = int(rng.integers(8, 15))
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = T
            obs = g.create_group("obs")
            for k, d in (
                ("robot0_eef_pos", 3),
                ("robot0_eef_quat", 4),
                ("robot0_gripper_qpos", 2),
                ("object", obj_dim),
            ):
                if drop != f"demo_{i}/obs/{k}":
                    obs.create_dataset(
                        k, data=rng.normal(scale=0.3, size=(T, d)) - 5.0
                    )  # all negative
            if drop != f"demo_{i}/actions":
                g.create_dataset("actions", data=rng.uniform(-1, 1, size=(T, 7)))
            g.create_dataset("rewards", data=np.r_[np.zeros(T - 1), 1.0])
            g.create_dataset("dones", data=np.r_[np.zeros(T - 1), 1.0])
            names.append(f"demo_{i}")
        if mask:
            m = f.create_group("mask")
            m.create_dataset("train", data=np.array([n.encode() for n in names[:-1]]))
            m.create_dataset("valid", data=np.array([names[-1].encode()]))
    return path


def test_conversion_writes_dppo_layout(tmp_path):
    src = write_robomimic(tmp_path / "lift.hdf5")
    s = convert_robomimic(ConvertConfig(file=src, task="lift", out=tmp_path / "out"))
    assert s["demonstrations"] == 5 and s["val_demos"] == 1
    tr, va = load_npz(tmp_path / "out/train.npz"), load_npz(tmp_path / "out/val.npz")
    assert tr.obs_dim == 19 and tr.action_dim == 7 and tr.n_traj == 4 and va.n_traj == 1
    norm = np.load(tmp_path / "out/normalization.npz")
    assert set(norm.files) == {"obs_min", "obs_max", "action_min", "action_max"}
    # statistics from +/-inf: every observation is negative, so obs_max must be negative too
    assert np.all(norm["obs_max"] < 0)
    both = np.concatenate([tr.states, va.states])
    assert both.min() >= -1 - 1e-6 and both.max() <= 1 + 1e-6
    # observation order: eef_pos first
    with h5py.File(src) as f:
        raw0 = f["data/demo_0/obs/robot0_eef_pos"][0]
    lo, hi = norm["obs_min"][:3], norm["obs_max"][:3]
    np.testing.assert_allclose(tr.states[0, :3], 2 * (raw0 - lo) / (hi - lo + 1e-6) - 1, atol=1e-5)


def test_missing_keys_are_listed(tmp_path):
    src = write_robomimic(tmp_path / "bad.hdf5", drop="demo_2/obs/object")
    with pytest.raises(DatasetError, match=r"lacks required dataset\(s\): data/demo_2/obs/object"):
        convert_robomimic(ConvertConfig(file=src, task="lift", out=tmp_path / "o"))
    assert not (tmp_path / "o" / "train.npz").exists()


def test_wrong_task_is_refused(tmp_path):
    src = write_robomimic(tmp_path / "can.hdf5", obj_dim=14, env_name="PickPlaceCan")
    with pytest.raises(DatasetError, match="recorded in env 'PickPlaceCan'"):
        convert_robomimic(ConvertConfig(file=src, task="lift", out=tmp_path / "o"))
    src2 = write_robomimic(tmp_path / "odd.hdf5", obj_dim=14, env_name="Lift")
    with pytest.raises(
        DatasetError, match="obs/action dims 23/7, but task 'robomimic-lift' needs 19/7"
    ):
        convert_robomimic(ConvertConfig(file=src2, task="lift", out=tmp_path / "o"))


def test_cli_convert_then_pretrain_smoke(tmp_path, capsys):
    src = write_robomimic(tmp_path / "lift.hdf5", n_demos=6, mask=False)
    assert (
        main(
            [
                "convert-robomimic",
                str(src),
                "--task",
                "lift",
                "--out",
                str(tmp_path / "d"),
                "--val-split",
                "0.3",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["val_demos"] == 2
    assert (
        main(
            [
                "pretrain",
                "--data",
                str(tmp_path / "d"),
                "--out",
                str(tmp_path / "r"),
                "--arch",
                "small",
                "--epochs",
                "1",
                "--no-progress",
                "--device",
                "cpu",
                "--task",
                "robomimic-lift",
            ]
        )
        == 0
    )
