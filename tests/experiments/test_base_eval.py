"""The frozen base's evaluation, shared by the runs of a sweep that would repeat it: once per key,
the same numbers a run would compute itself, nothing else in the run changed, a wait (not a
second evaluation) for a run that arrives while another evaluates, and a fresh evaluation after
a killed holder or a damaged file."""

import csv
import dataclasses
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pss.experiments.base_eval import SharedBaseEval, base_eval_key
from pss.experiments.sweeps import sweep
from pss.learning.run_folder import config_from_record


def _smoke(tmp_path, run_id: str, name: str, **over):
    """fetch-smoke's run ``run_id`` (seed 0) with the frozen base evaluated, in tmp_path/name."""
    defn = sweep("fetch-smoke").definition((0,))
    rec = next(r for r in defn["runs"] if r["id"] == run_id)["train"]
    cfg = config_from_record(rec)
    return dataclasses.replace(cfg, run_dir=tmp_path / name, eval_base=True, progress=False, **over)


def _evals_without_wall(path):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(open(path))]


def _base(run_dir):
    return json.loads((run_dir / "base_eval.json").read_text())


def test_runs_that_share_a_base_and_seed_evaluate_it_once_and_are_otherwise_unchanged(tmp_path):
    pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")
    import torch

    from pss.experiments.runner import train

    cache = tmp_path / "base-evals"
    full = train(_smoke(tmp_path, "full-s0", "full"), base_eval_cache=cache)
    # "auto" is the CPU here as "cpu" is: the key holds the device the run resolved
    auto = "auto" if not torch.cuda.is_available() else "cpu"
    pss = train(_smoke(tmp_path, "pss-top-k8-s0", "pss", device=auto), base_eval_cache=cache)
    alone = train(_smoke(tmp_path, "pss-top-k8-s0", "pss-alone"))  # no sharing
    other_seed = train(
        _smoke(tmp_path, "pss-top-k8-s0", "pss-seed1", seed=1), base_eval_cache=cache
    )

    # the PSS run copied full latent's evaluation: the same record, wall time included, which a
    # second evaluation could not reproduce to the microsecond
    assert _base(full)["computed_in"] == f"{tmp_path.name}/full"
    assert _base(pss) == _base(full)
    # ... and it is the evaluation the PSS run computes when it shares nothing
    mine = _base(alone)
    assert mine["computed_in"] == f"{tmp_path.name}/pss-alone"
    same = ("episodes", "successes", "success_rate", "mean_length", "env_steps", "seed", "n_envs")
    assert {k: mine[k] for k in same} == {k: _base(pss)[k] for k in same}
    # skipping the evaluation changed nothing else in the run
    assert _evals_without_wall(pss / "evals.csv") == _evals_without_wall(alone / "evals.csv")
    # another seed means other episodes: evaluated in its own run, under its own key
    assert _base(other_seed)["computed_in"] == f"{tmp_path.name}/pss-seed1"
    assert _base(other_seed)["seed"] != _base(pss)["seed"]
    published = sorted(p.parent.name for p in cache.glob("*/base_eval.json"))
    assert len(published) == 2


def _cfg(**over):
    defn = sweep("fetch-smoke").definition((0,))
    return dataclasses.replace(config_from_record(defn["runs"][0]["train"]), **over)


_RECORD = {
    "checkpoint_hash": "aaaa",
    "generator": {"family": "diffusion", "nfe": 8},
    "pss_version": "0.1.0",
    "git_revision": "f566f5a",
}


def test_the_key_follows_what_the_evaluation_reads_and_ignores_learning_settings(monkeypatch):
    import pss.experiments.base_eval as base_eval

    key = base_eval_key(_cfg(), _RECORD, "n1", "cpu")
    monkeypatch.setattr(base_eval, "code_digest", lambda: "other sources")
    other_code = base_eval_key(_cfg(), _RECORD, "n1", "cpu")
    monkeypatch.undo()
    assert base_eval_key(_cfg(), _RECORD, "n1", "cpu") == key
    learning = [
        _cfg(mode="pss", k=4, basis="random"),
        _cfg(total_env_steps=999, warmup_steps=1, updates_per_vector_step=3.0),
        _cfg(sac=dataclasses.replace(_cfg().sac, hidden=(64, 64), actor_lr=1e-4)),
        _cfg(eval_every=7, n_envs=1),
    ]
    for cfg in learning:
        assert base_eval_key(cfg, _RECORD, "n1", "cpu") == key
    evaluation = [
        (_cfg(seed=1), _RECORD, "n1", "cpu"),
        (_cfg(eval_episodes=5), _RECORD, "n1", "cpu"),
        (_cfg(eval_n_envs=1), _RECORD, "n1", "cpu"),
        (_cfg(task="fetch-push"), _RECORD, "n1", "cpu"),
        (_cfg(threads=2), _RECORD, "n1", "cpu"),
        (_cfg(), {**_RECORD, "checkpoint_hash": "bbbb"}, "n1", "cpu"),
        (_cfg(), {**_RECORD, "generator": {"family": "diffusion", "nfe": 4}}, "n1", "cpu"),
        (_cfg(), {**_RECORD, "pss_version": "0.2.0"}, "n1", "cpu"),
        (_cfg(), _RECORD, "n2", "cpu"),
        (_cfg(), _RECORD, "n1", "cuda:0"),
    ]
    keys = [base_eval_key(*args) for args in evaluation] + [other_code]
    assert key not in keys and len(set(keys)) == len(keys)


def test_the_code_digest_changes_with_any_source_file_and_not_otherwise(tmp_path, monkeypatch):
    import shutil

    import pss
    import pss.experiments.base_eval as base_eval

    real = Path(pss.__file__).resolve().parent
    copy = tmp_path / "pss"
    shutil.copytree(real, copy, ignore=shutil.ignore_patterns("__pycache__", "*.pt", "*.npz"))
    base_eval.code_digest.cache_clear()
    try:
        here = base_eval.code_digest()
        monkeypatch.setattr(pss, "__file__", str(copy / "__init__.py"))
        base_eval.code_digest.cache_clear()
        assert base_eval.code_digest() == here  # same sources elsewhere: the same code
        f = copy / "experiments" / "evaluate.py"
        f.write_text(f.read_text() + "\n# an uncommitted edit\n")
        base_eval.code_digest.cache_clear()
        assert base_eval.code_digest() != here
    finally:
        base_eval.code_digest.cache_clear()


def test_a_run_that_arrives_while_another_evaluates_waits_and_takes_its_result(tmp_path, capsys):
    order: list[str] = []
    holding = threading.Event()

    def first():
        with SharedBaseEval(tmp_path, "k") as s:
            assert s.result is None
            holding.set()
            time.sleep(0.5)
            order.append("first published")
            s.publish({"success_rate": 0.5, "episodes": 4}, computed_in="a")

    t = threading.Thread(target=first)
    t.start()
    assert holding.wait(10)
    with SharedBaseEval(tmp_path, "k") as second:
        order.append("second entered")
        assert second.result == {"success_rate": 0.5, "episodes": 4, "computed_in": "a"}
    t.join()
    assert order == ["first published", "second entered"]
    assert "waiting for another run of the sweep to finish evaluating" in capsys.readouterr().err


def test_env_workers_forked_during_the_evaluation_do_not_keep_the_lock(tmp_path):
    import multiprocessing as mp

    ctx = mp.get_context("fork")  # how the evaluation's AsyncVectorEnv starts its workers
    with SharedBaseEval(tmp_path, "k") as s:
        worker = ctx.Process(target=time.sleep, args=(60,), daemon=True)
        worker.start()
        s.publish({"success_rate": 0.75}, computed_in="a")
    try:
        assert worker.is_alive()
        # the worker still holds a copy of the lock file; the next run must get in regardless
        assert _enter_in_a_thread(tmp_path, "k", 10) == {"success_rate": 0.75, "computed_in": "a"}
    finally:
        worker.kill()
        worker.join()


def _enter_in_a_thread(folder, key, timeout=20.0):
    got: list = []

    def go():
        with SharedBaseEval(folder, key) as s:
            got.append(s.result)

    t = threading.Thread(target=go, daemon=True)
    t.start()
    t.join(timeout)
    assert got, f"SharedBaseEval({folder}, {key}) still waits after {timeout} s"
    return got[0]


def test_a_run_killed_while_evaluating_leaves_the_next_one_free_to_evaluate(tmp_path):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\n"
            "from pss.experiments.base_eval import SharedBaseEval\n"
            f"with SharedBaseEval({str(tmp_path)!r}, 'k'):\n"
            "    print('holding', flush=True)\n"
            "    time.sleep(600)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "holding"
        waiter: list = []
        t = threading.Thread(target=lambda: waiter.append(_enter_in_a_thread(tmp_path, "k", 60)))
        t.start()
        time.sleep(1.0)
        assert not waiter  # held: the second run waits
        holder.kill()
        holder.wait()
        t.join(60)
        assert waiter == [None]  # free, and nothing was published: it evaluates
    finally:
        holder.kill()


@pytest.mark.parametrize(
    "content", ["", '{"success_rate": 0.5', '{"episodes": 4}', "[0.5]"], ids=repr
)
def test_a_published_file_that_cannot_be_read_is_evaluated_again(tmp_path, content):
    (tmp_path / "k").mkdir()
    (tmp_path / "k" / "base_eval.json").write_text(content)
    assert _enter_in_a_thread(tmp_path, "k") is None
    with SharedBaseEval(tmp_path, "k") as s:
        s.publish({"success_rate": 0.25}, computed_in="b")
    assert _enter_in_a_thread(tmp_path, "k") == {"success_rate": 0.25, "computed_in": "b"}


def test_outside_a_sweep_nothing_is_shared_or_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with SharedBaseEval(None, "k") as s:
        assert s.result is None
        assert s.publish({"success_rate": 1.0}, computed_in="solo") == {
            "success_rate": 1.0,
            "computed_in": "solo",
        }
    assert list(tmp_path.iterdir()) == []
