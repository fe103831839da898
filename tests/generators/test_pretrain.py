"""Pretraining: loss goes down, checkpoints round-trip, a killed run resumes exactly, `pss info`."""

import json

import numpy as np
import pytest
import torch

from pss.cli import main
from pss.generators import load_generator, save_generator
from pss.generators.pretrain import PretrainConfig, lr_factor, pretrain
from pss.utils.common import read_json


def small_cfg(data, out, **kw):
    base = dict(
        data=data,
        out=out,
        arch="small",
        epochs=6,
        batch_size=64,
        val_every=2,
        save_every=2,
        snapshot_every=0,
        progress=False,
        device="cpu",
        task="",
        warmup_steps=5,
    )
    base.update(kw)
    return PretrainConfig(**base)


def read_metrics(out):
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("family", ["diffusion", "flow"])
def test_tiny_training_run_lowers_the_loss(tiny_dataset, tmp_path, family):
    out = tmp_path / f"run_{family}"
    best = pretrain(small_cfg(tiny_dataset, out, family=family, epochs=12, lr=1e-3, batch_size=32))
    losses = [m["loss"] for m in read_metrics(out) if m["event"] == "train"]
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:2])
    vals = [m["val_mse"] for m in read_metrics(out) if m["event"] == "val"]
    assert len(vals) == 6 and min(vals) < vals[0]
    for name in (
        "config.json",
        "state.pt",
        "last.pt",
        "best.pt",
        "normalization.npz",
        "summary.json",
    ):
        assert (out / name).exists(), name
    gen = load_generator(best)
    assert gen.family == family and gen.metadata["task"] == ""
    assert gen.metadata["val_mse"] == pytest.approx(min(vals))


def test_checkpoint_round_trip_decodes_identically(tiny_dataset, tmp_path):
    best = pretrain(small_cfg(tiny_dataset, tmp_path / "r", epochs=2))
    g1 = load_generator(best)
    save_generator(g1, tmp_path / "copy.pt")
    g2 = load_generator(tmp_path / "copy.pt")
    obs, w = torch.randn(7, g1.obs_dim), torch.randn(7, g1.noise_dim)
    assert torch.equal(g1.decode(obs, w), g2.decode(obs, w))
    np.testing.assert_array_equal(g1.normalization.obs_max, g2.normalization.obs_max)
    assert g2.config == g1.config


def test_killed_run_resumes_to_the_same_result(tiny_dataset, tmp_path, monkeypatch):
    full = tmp_path / "full"
    pretrain(small_cfg(tiny_dataset, full, epochs=6))
    part = tmp_path / "part"
    from pss.data import npz

    calls = {"n": 0}
    real_get = npz.WindowBatches.get

    def dying_get(self, idx):
        calls["n"] += 1
        if calls["n"] == 28:  # epoch 6, after epoch 5 was logged; state on disk is from epoch 4
            raise KeyboardInterrupt
        return real_get(self, idx)

    monkeypatch.setattr(npz.WindowBatches, "get", dying_get)
    with pytest.raises(KeyboardInterrupt):
        pretrain(small_cfg(tiny_dataset, part, epochs=6))
    monkeypatch.setattr(npz.WindowBatches, "get", real_get)
    assert torch.load(part / "state.pt", weights_only=False)["epoch"] == 4
    pretrain(small_cfg(tiny_dataset, part, epochs=6))  # the same command resumes
    a, b = (
        torch.load(full / "last.pt", weights_only=False),
        torch.load(part / "last.pt", weights_only=False),
    )
    for k in a["ema"]:
        torch.testing.assert_close(a["ema"][k], b["ema"][k], atol=1e-6, rtol=0)
    la = {m["epoch"]: m["loss"] for m in read_metrics(full) if m["event"] == "train"}
    epochs_b = [m["epoch"] for m in read_metrics(part) if m["event"] == "train"]
    assert epochs_b == [1, 2, 3, 4, 5, 6]  # epoch 5, logged before the kill, is not duplicated
    lb = {m["epoch"]: m["loss"] for m in read_metrics(part) if m["event"] == "train"}
    np.testing.assert_allclose([la[e] for e in la], [lb[e] for e in la], rtol=1e-5)


def test_changed_config_refuses_to_resume(tiny_dataset, tmp_path):
    out = tmp_path / "r"
    pretrain(small_cfg(tiny_dataset, out, epochs=2))
    from pss.errors import PSSError

    with pytest.raises(PSSError, match=r"different \['lr'\]"):
        pretrain(small_cfg(tiny_dataset, out, epochs=2, lr=3e-4))


def test_dataset_of_another_task_is_refused(tiny_dataset, tmp_path):
    from pss.errors import PSSError

    with pytest.raises(PSSError, match="obs/action dims 5/3, but task 'robomimic-lift' needs 19/7"):
        pretrain(small_cfg(tiny_dataset, tmp_path / "r", task="lift"))


def test_lr_schedule_warmup_then_cosine():
    assert lr_factor(0, 100, 1000, 0.1) == pytest.approx(0.01)
    assert lr_factor(99, 100, 1000, 0.1) == pytest.approx(1.0)
    assert lr_factor(100, 100, 1000, 0.1) == pytest.approx(1.0)
    assert lr_factor(550, 100, 1000, 0.1) == pytest.approx(0.55)
    assert lr_factor(1000, 100, 1000, 0.1) == pytest.approx(0.1)


def test_cli_pretrain_and_info_json(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(
        [
            "pretrain",
            "--data",
            str(tiny_dataset),
            "--out",
            str(out),
            "--arch",
            "small",
            "--epochs",
            "2",
            "--no-progress",
            "--device",
            "cpu",
            "--family",
            "flow",
        ]
    )
    assert rc == 0
    capsys.readouterr()
    assert main(["info", str(out / "best.pt"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["family"] == "flow" and info["obs_dim"] == 5 and info["noise_dim"] == 12
    assert info["horizon"] == 4 and info["action_dim"] == 3 and info["nfe"] == 8
    assert info["metadata"]["epoch"] == 2 and "dataset_hash" in info["metadata"]
    cfg = read_json(out / "config.json")
    assert cfg["pretrain"]["lr"] == 1e-4 and cfg["generator"]["family"] == "flow"


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pss: error:") and "does not exist" in err and "\n" not in err
    assert (
        main(["pretrain", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress"])
        == 2
    )
    assert "train.npz" in capsys.readouterr().err


def test_help_documents_every_field(capsys):
    assert main(["pretrain", "--help"]) == 0
    text = capsys.readouterr().out
    for flag in ("--data", "--out", "--family", "--epochs", "--ema-decay", "--val-split", "--seed"):
        assert flag in text


def test_a_refused_resume_changes_nothing_and_operational_fields_may_change(tiny_dataset, tmp_path):
    """The run-folder rules: a refusal leaves every byte as it was; the budget and the
    operational fields (where and how it runs) may change on resume."""
    from pss.errors import PSSError

    out = tmp_path / "r"
    pretrain(small_cfg(tiny_dataset, out, epochs=2))
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(PSSError, match=r"different \['batch_size', 'lr'\]"):
        pretrain(small_cfg(tiny_dataset, out, epochs=2, lr=3e-4, batch_size=32))
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    # found after config.json was rewritten (a longer budget): a damaged state, undone too
    (out / "state.pt").write_bytes(b"not a torch file")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(PSSError, match="pretraining state"):
        pretrain(small_cfg(tiny_dataset, out, epochs=3))
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    (out / "state.pt").unlink()
    (out / "tb").rename(tmp_path / "tb-aside")  # start again from epoch 0 in the same folder
    for name in ("metrics.jsonl", "last.pt", "best.pt", "summary.json"):
        (out / name).unlink(missing_ok=True)
    pretrain(small_cfg(tiny_dataset, out, epochs=2))
    # more epochs, another save/validation cadence: the same run, resumed (its first two
    # epochs' lines are kept as they were: a restart would rewrite them)
    first = (out / "metrics.jsonl").read_text()
    pretrain(small_cfg(tiny_dataset, out, epochs=3, val_every=1, save_every=1))
    assert (out / "metrics.jsonl").read_text().startswith(first)
    epochs = [m["epoch"] for m in read_metrics(out) if m["event"] == "train"]
    assert epochs == [1, 2, 3]
    # a record written before a field existed still resumes (the field takes its default)
    rec = read_json(out / "config.json")
    del rec["pretrain"]["snapshot_every"], rec["pretrain"]["min_lr"]
    (out / "config.json").write_text(json.dumps(rec))
    first = (out / "metrics.jsonl").read_text()
    pretrain(small_cfg(tiny_dataset, out, epochs=4))
    assert (out / "metrics.jsonl").read_text().startswith(first)
    assert [m["epoch"] for m in read_metrics(out) if m["event"] == "train"] == [1, 2, 3, 4]
    # the places of the data and of the folder are operational too
    import shutil

    moved = shutil.copytree(tiny_dataset, tmp_path / "moved-data")
    pretrain(small_cfg(moved, out, epochs=5))
    assert [m["epoch"] for m in read_metrics(out) if m["event"] == "train"] == [1, 2, 3, 4, 5]


def test_a_second_writer_is_refused_by_the_folders_lock(tiny_dataset, tmp_path):
    from pss.errors import PSSError
    from pss.utils.folders import RunLock

    out = tmp_path / "r"
    held = RunLock(out)  # another process's lock, as a rerun beside a running pretrain sees it
    try:
        with pytest.raises(PSSError, match="is in use by another process"):
            pretrain(small_cfg(tiny_dataset, out, epochs=1))
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # nothing written
    finally:
        held.release()
    pretrain(small_cfg(tiny_dataset, out, epochs=1))
