"""``pss demos``: collect scripted demonstrations of mixed proficiency in DPPO's layout.

Operators take turns (round robin among those still below their quota of successes); every
attempt has its own seed, and only successful episodes are kept, as RoboMimic does. Accepted
episodes are written as they come to ``OUT/.parts`` with a log of every attempt, so a killed run
continues where it stopped when the same command is run again. At the end::

    OUT/train.npz           normalized states/actions, rewards, terminals, traj_lengths (DPPO)
    OUT/normalization.npz   obs/action min/max (from +/-inf)
    OUT/demos.json          per operator: attempts, successes, mean length; totals
    OUT/images.npz          with --camera: image.<camera> uint8 [N, H, W, 3], row i the frame
                            the policy saw at train.npz's state i (the operators act on the
                            simulator's state; the frames are what a visual policy sees)
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pss.data.normalization import Normalization
from pss.data.npz import Trajectories, save_npz
from pss.envs.registry import make_env
from pss.errors import PSSError
from pss.scripted.base import Expert
from pss.scripted.operators import OPERATORS, Operator, operator
from pss.tasks import task_spec
from pss.utils.common import derive_seed, load_npz, progress_bar, read_json, write_json
from pss.utils.common import save_npz as save_arrays
from pss.utils.fields import ranged
from pss.utils.paths import check_output_dir


def expert_class(task: str) -> type[Expert]:
    """The scripted expert of a task (a task steering another's bases shares its simulator, and
    so its expert)."""
    spec = task_spec(task)
    name = spec.bases_of
    if spec.factory is not None:
        raise PSSError(
            f"task '{spec.name}' is an env of your own: PSS has no scripted expert for it "
            "(record your demonstrations in DPPO's npz format instead)"
        )
    if name.startswith("fetch"):
        from pss.scripted import fetch

        return {
            "fetch-pick-place": fetch.FetchPickPlaceExpert,
            "fetch-push": fetch.FetchPushExpert,
        }[name]
    from pss.scripted import robomimic

    return {
        "robomimic-lift": robomimic.LiftExpert,
        "robomimic-can": robomimic.CanExpert,
        "robomimic-square": robomimic.SquareExpert,
    }[name]


@dataclass
class DemosConfig:
    """Collect scripted demonstrations from six operators of mixed skill (successes only)."""

    task: str
    """Task name (robomimic-lift, robomimic-can, robomimic-square, fetch-pick-place, fetch-push)."""
    out: Path
    """Output folder (DPPO layout); rerunning the same command resumes."""
    episodes: ranged(int, ge=1) = 300
    """Successful demonstrations to keep, split evenly over the operators (RoboMimic MH: 300)."""
    operators: tuple[str, ...] = tuple(op.name for op in OPERATORS)
    """Operator profiles to use (default: all six)."""
    max_attempts_factor: ranged(float, ge=1) = 30.0
    """Give up on an operator after quota * factor attempts."""
    seed: int = 0
    camera: str | None = None
    """Also record this simulator camera's frame at every step (images.npz, docs/visual.md)."""
    image_size: ranged(int, ge=8) = 64
    """Side of the square frames, in pixels (with --camera)."""
    progress: bool = True


def run_episode(env, expert: Expert, seed: int) -> tuple[dict[str, np.ndarray], bool]:
    """Roll one scripted episode in a raw (unnormalized) env; returns arrays and success. A task
    with named features records their vector part (DPPO's npz holds one state vector)."""
    spec = env.unwrapped.observation_spec
    flat = (lambda o: o) if spec.is_state else spec.vector_part  # noqa: E731
    cameras = spec.image_features
    obs, _ = env.reset(seed=seed)
    states, actions, rewards = [], [], []
    frames: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
    terminated = truncated = False
    info = {"is_success": False}
    while not (terminated or truncated):
        a = expert.act(env)
        states.append(flat(obs))
        for c in cameras:
            frames[c].append(obs[c])
        actions.append(a)
        obs, r, terminated, truncated, info = env.step(a)
        rewards.append(r)
    n = len(actions)
    term = np.zeros(n, bool)
    term[-1] = bool(terminated)
    return (
        {
            "states": np.asarray(states, np.float64),
            "actions": np.asarray(actions, np.float64),
            "rewards": np.asarray(rewards, np.float32),
            "terminals": term,
            **{c: np.asarray(f, np.uint8) for c, f in frames.items()},
        },
        bool(info["is_success"]),
    )


def _quotas(n: int, ops: list[Operator]) -> dict[str, int]:
    base, extra = divmod(n, len(ops))
    return {op.name: base + (1 if i < extra else 0) for i, op in enumerate(ops)}


def collect_demos(cfg: DemosConfig) -> dict:
    """Run (or resume) a collection; returns the summary written to ``demos.json``."""
    spec = task_spec(cfg.task)
    if cfg.episodes < 1:
        raise PSSError(f"field 'episodes' must be >= 1, got {cfg.episodes}")
    try:
        ops = [operator(n) for n in cfg.operators]
    except KeyError as e:
        raise PSSError(str(e.args[0])) from None
    expert_cls = expert_class(cfg.task)
    out = check_output_dir(cfg.out, "out")
    parts = out / ".parts"
    parts.mkdir(parents=True, exist_ok=True)
    log_path = parts / "attempts.jsonl"
    meta_path = parts / "collection.json"
    meta = {
        "task": spec.name,
        "episodes": cfg.episodes,
        "operators": [o.name for o in ops],
        "seed": cfg.seed,
    }
    if cfg.camera is not None:  # a collection without a camera keeps its record as before
        meta.update(camera=cfg.camera, image_size=cfg.image_size)
    if meta_path.exists():
        held = read_json(meta_path, "collection record (resume)")
        if held != meta:
            raise PSSError(
                f"'{out}' holds a collection with different settings {str(held)[:200]}; "
                "use a new --out"
            )
    records = _read_attempts(
        log_path, parts
    )  # before anything is written: a refusal changes nothing
    write_json(meta_path, meta)

    quotas = _quotas(cfg.episodes, ops)
    attempts = {o.name: 0 for o in ops}
    successes = {o.name: 0 for o in ops}
    lengths: dict[str, list[int]] = {o.name: [] for o in ops}
    next_attempt = 0
    for rec in records:
        if rec["operator"] not in attempts:
            raise PSSError(
                f"'{log_path}' names operator '{rec['operator']}', not one of this collection's "
                f"{list(attempts)}; it is damaged"
            )
        attempts[rec["operator"]] += 1
        successes[rec["operator"]] += int(rec["success"])
        if rec["success"]:
            lengths[rec["operator"]].append(rec["length"])
        next_attempt = max(next_attempt, rec["attempt"] + 1)

    env = make_env(spec.name, **camera_options(cfg))
    bar = progress_bar(
        total=cfg.episodes,
        initial=sum(successes.values()),
        desc=f"demos {spec.name}",
        unit="demo",
        disable=not cfg.progress,
    )
    t0 = time.time()
    steps = 0
    try:
        while True:
            active = [
                o
                for o in ops
                if successes[o.name] < quotas[o.name]
                and attempts[o.name] < quotas[o.name] * cfg.max_attempts_factor
            ]
            if not active:
                break
            op = active[next_attempt % len(active)]
            seed = derive_seed(cfg.seed, "demo-episode", next_attempt)
            expert = expert_cls(op, np.random.default_rng([cfg.seed, next_attempt]))
            ep, ok = run_episode(env, expert, seed)
            steps += len(ep["actions"])
            if ok:  # the part first, by one rename; then its line: a kill never logs a lost part
                save_arrays(parts / f"attempt_{next_attempt:06d}.npz", **ep)
            with open(log_path, "a") as f:
                f.write(
                    json.dumps(
                        {
                            "attempt": next_attempt,
                            "operator": op.name,
                            "seed": seed,
                            "success": ok,
                            "length": len(ep["actions"]),
                        }
                    )
                    + "\n"
                )
            attempts[op.name] += 1
            if ok:
                successes[op.name] += 1
                lengths[op.name].append(len(ep["actions"]))
                bar.update(1)
            next_attempt += 1
            bar.set_postfix(
                attempts=next_attempt, steps_s=f"{steps / max(time.time() - t0, 1e-9):.0f}"
            )
    finally:
        bar.close()
        env.close()
    return _assemble(out, spec.name, ops, attempts, successes, lengths, log_path, cfg)


_RECORD = {"attempt": int, "operator": str, "seed": int, "success": bool, "length": int}


def _read_attempts(log_path: Path, parts: Path) -> list[dict]:
    """The attempts a killed collection logged, made whole for its resume.

    A last line cut by the kill is dropped; a successful attempt whose part file is missing or
    unreadable is dropped with it (and the part deleted), so it is collected again. The log is
    rewritten to what is kept, so the next line never lands on a cut one. Any other line that is
    not one of this command's records means a damaged log: one :class:`PSSError` line.
    """
    if not log_path.exists():
        return []
    try:
        text = log_path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise PSSError(f"attempt log '{log_path}' cannot be read ({type(e).__name__})") from None
    lines = text.splitlines()
    kept: list[dict] = []
    changed = bool(text) and not text.endswith("\n")
    for i, line in enumerate(lines):
        try:
            rec = json.loads(line)
            ok = isinstance(rec, dict) and all(
                isinstance(rec.get(k), t) and (t is not int or not isinstance(rec.get(k), bool))
                for k, t in _RECORD.items()
            )
        except json.JSONDecodeError:
            ok = False
        if not ok:
            if i == len(lines) - 1 and not text.endswith("\n"):  # cut by a kill mid-write: redone
                changed = True
                continue
            raise PSSError(
                f"attempt log '{log_path}' line {i + 1} is not an attempt record (expected a JSON "
                "object with attempt, operator, seed, success, length); it is damaged: use a new "
                "--out or delete the folder"
            )
        if rec["success"]:
            part = parts / f"attempt_{rec['attempt']:06d}.npz"
            try:
                load_npz(part, "demonstration part", ("states", "actions"))
            except PSSError:
                part.unlink(missing_ok=True)
                changed = True
                continue
        kept.append(rec)
    if changed:
        tmp = log_path.with_name(log_path.name + ".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
        tmp.replace(log_path)
    return kept


def camera_options(cfg: DemosConfig) -> dict:
    """``make_env``'s camera keywords for ``cfg`` (none without a camera)."""
    if cfg.camera is None:
        return {}
    return {"camera": cfg.camera, "image_size": cfg.image_size}


def _assemble(out, task, ops, attempts, successes, lengths, log_path, cfg) -> dict:
    recs = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    ok = sorted({r["attempt"] for r in recs if r["success"]})
    if not ok:
        raise PSSError(f"no successful demonstration for task '{task}'; nothing written")
    eps = [load_npz(out / ".parts" / f"attempt_{a:06d}.npz", "demonstration part") for a in ok]
    if cfg.camera is not None:
        feature = f"image.{cfg.camera}"
        save_arrays(out / "images.npz", **{feature: np.concatenate([e[feature] for e in eps])})
    raw = Trajectories(
        np.concatenate([e["states"] for e in eps]).astype(np.float64),
        np.concatenate([e["actions"] for e in eps]).astype(np.float64),
        np.concatenate([e["rewards"] for e in eps]),
        np.concatenate([e["terminals"] for e in eps]),
        np.array([len(e["actions"]) for e in eps], np.int64),
    )
    norm = Normalization.from_data(raw.states, raw.actions)
    norm.save(out / "normalization.npz")
    save_npz(
        out / "train.npz",
        Trajectories(
            norm.normalize_obs(raw.states),
            norm.normalize_action(raw.actions),
            raw.rewards,
            raw.terminals,
            raw.traj_lengths,
        ),
    )
    spec = task_spec(task)
    per_op = {
        o.name: {
            "skill": o.skill,
            "attempts": attempts[o.name],
            "successes": successes[o.name],
            "success_rate": successes[o.name] / max(attempts[o.name], 1),
            "mean_length": float(np.mean(lengths[o.name])) if lengths[o.name] else None,
        }
        for o in ops
    }
    summary = {
        "task": task,
        "demonstrations": int(raw.n_traj),
        "transitions": int(raw.n_steps),
        "mean_length": float(np.mean(raw.traj_lengths)),
        "reference_mean_length": spec.demo_mean_length,
        "attempts": sum(attempts.values()),
        "operators": per_op,
        "seed": cfg.seed,
        "source": "scripted (pss demos)",
    }
    if cfg.camera is not None:
        summary["images"] = {
            "file": "images.npz",
            "feature": f"image.{cfg.camera}",
            "shape": [int(raw.n_steps), cfg.image_size, cfg.image_size, 3],
        }
    if raw.n_traj < cfg.episodes:
        summary["shortfall"] = (
            f"{cfg.episodes - raw.n_traj} operator quota(s) unmet within max_attempts_factor"
        )
    write_json(out / "demos.json", summary)
    return summary


def run_demos_command(cfg: DemosConfig) -> None:
    """``pss demos``: collect, then print the summary as JSON."""
    from pss.utils.common import dumps

    print(dumps(collect_demos(cfg)))
