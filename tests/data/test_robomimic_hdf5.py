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


def _raw_from_file(src):
    """Observations (in RoboMimic's order) and actions of every demo, read with h5py only."""
    with h5py.File(src) as f:
        demos = sorted(f["data"], key=lambda n: int(n.split("_")[1]))
        obs = [
            np.concatenate(
                [
                    f[f"data/{d}/obs/{k}"][()]
                    for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
                ],
                1,
            )
            for d in demos
        ]
        act = [f[f"data/{d}/actions"][()] for d in demos]
    return obs, act


def test_conversion_keeps_every_demo_and_its_statistics_come_from_the_file(tmp_path):
    src = write_robomimic(tmp_path / "lift.hdf5", n_demos=12)  # demo_10 sorts before demo_2 as text
    s = convert_robomimic(ConvertConfig(file=src, task="lift", out=tmp_path / "out"))
    # DPPO's pipeline (and the paper's 300 MH demos): all demos train, the mask is not used
    assert (s["demonstrations"], s["train_demos"], s["val_demos"]) == (12, 12, 0)
    assert not (tmp_path / "out" / "val.npz").exists()
    tr = load_npz(tmp_path / "out/train.npz")
    obs, act = _raw_from_file(src)
    obs_all, A = np.concatenate(obs), np.concatenate(act)
    norm = np.load(tmp_path / "out/normalization.npz")
    assert set(norm.files) == {"obs_min", "obs_max", "action_min", "action_max"}
    # min/max of all 19 columns, straight from the file (every observation is negative, so a
    # statistic started from 0 instead of +/-inf would show here)
    np.testing.assert_allclose(norm["obs_min"], obs_all.min(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(norm["obs_max"], obs_all.max(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(norm["action_min"], A.min(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(norm["action_max"], A.max(0), rtol=0, atol=1e-12)
    assert np.all(norm["obs_max"] < 0)
    # every column, in order, in DPPO's map 2 (x - min) / (max - min + 1e-6) - 1
    expected = 2 * (obs_all - obs_all.min(0)) / (obs_all.max(0) - obs_all.min(0) + 1e-6) - 1
    np.testing.assert_allclose(tr.states, expected, atol=1e-5)
    np.testing.assert_allclose(
        tr.actions, 2 * (A - A.min(0)) / (A.max(0) - A.min(0) + 1e-6) - 1, atol=1e-5
    )
    assert tr.traj_lengths.tolist() == [len(a) for a in act]


def test_the_mask_split_is_an_option(tmp_path):
    src = write_robomimic(tmp_path / "lift.hdf5")
    s = convert_robomimic(ConvertConfig(file=src, task="lift", out=tmp_path / "out", use_mask=True))
    assert (s["train_demos"], s["val_demos"]) == (4, 1)
    va = load_npz(tmp_path / "out/val.npz")
    obs, act = _raw_from_file(src)
    assert va.traj_lengths.tolist() == [len(act[-1])]  # mask/valid holds the last demo
    allobs = np.concatenate(obs)
    lo, hi = allobs.min(0), allobs.max(0)
    np.testing.assert_allclose(va.states, 2 * (obs[-1] - lo) / (hi - lo + 1e-6) - 1, atol=1e-5)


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
