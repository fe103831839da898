"""``pss sweep NAME``: run a named sweep (``pss.experiments.sweeps``) locally or on Ray.

Sweep folder::

    OUT/sweep.json            the definition: sweep name, seeds, every run's resolved config
    OUT/status.json           per run: state (pending, running, done, failed, killed), error,
                              wall time, attempts, and where a reused run came from
    OUT/<run>-s<seed>/        a training run folder (pss train's layout) plus
                  log.txt     the run's own output
                  done.json   written when the run finished: final evaluation, wall time

Resumable: rerunning the command skips runs with ``done.json`` and restarts the others, which
resume from their last checkpoint (``pss train`` resumes by itself). A run that fails is
reported with the last line of its error and the others go on; the command then exits 1.
A run whose identical configuration already finished in a sibling sweep folder (same parent)
is reused, not recomputed: its summaries are copied and ``status.json`` says from where.

Locally: a pool of ``--workers`` runs at once (default: one per core), each a subprocess with
one learner thread. With ``--ray-address``: one Ray task per run on an existing cluster, each
asking ``--cpus-per-run`` / ``--gpus-per-run``; the run's small files (config, evals, metrics,
spectrum, basis, figures) come back into the sweep folder even when the task ran elsewhere.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import tyro

from pss.errors import MissingExtraError, PSSError
from pss.experiments.sweeps import SWEEPS, Sweep, sweep
from pss.utils import stopping
from pss.utils.common import progress_bar, read_json, write_json
from pss.utils.fields import ranged
from pss.utils.paths import check_output_dir

SUMMARY_FILES = (
    "config.json",
    "evals.csv",
    "metrics.jsonl",
    "base_eval.json",
    "spectrum.json",
    "basis.npz",
    "spectrum.png",
    "curve.png",
    "done.json",
)
"""A run's small files: what a sweep brings back from Ray and what a campaign commits."""


_NAME_HELP = f"Sweep name (pss.experiments.sweeps): {', '.join(SWEEPS)}."
"""Computed from the registry, so that ``--help`` lists every sweep there is."""


@dataclass
class SweepArgs:
    """Run a named sweep (preset x seeds x overrides) locally or on a Ray cluster; resumable."""

    name: Annotated[str, tyro.conf.Positional, tyro.conf.arg(help=_NAME_HELP)]
    seeds: tuple[int, ...] | None = None
    """Seeds to run (default: the sweep's own, e.g. 0-9 for fetch-main, 0-4 for fetch-k)."""
    runs: tuple[str, ...] | None = None
    """Run names to run (default: all of them), e.g. --runs pss-top-k8-pixels for one arm while
    another clone or a sibling sweep trains the rest; the folder still lists every run."""
    workers: ranged(int | None, ge=1) = None
    """Runs at once in the local pool (default: one per CPU core)."""
    ray_address: str | None = None
    """Address of an existing Ray cluster (host:port, or 'auto'); one Ray task per run."""
    cpus_per_run: ranged(float, gt=0) = 2.0
    """Ray: CPUs each run asks for (its learner thread and env workers)."""
    gpus_per_run: ranged(float, ge=0) = 0.0
    """Ray: GPUs each run asks for (set with --device cuda runs)."""
    out: Path | None = None
    """Sweep folder (default runs/sweeps/<name>)."""
    reuse: bool = True
    """Reuse identical finished runs found in sibling sweep folders."""
    progress: bool = True


# ---------------------------------------------------------------------------------- folder
def _comparable(defn: dict) -> dict[str, Any]:
    from pss.learning.run_folder import current_form

    # each run's train configuration as this PSS would write it: a field added since the sweep
    # began (with its default) is not a different definition; nor is a new spelling of the same
    # configuration (a preset whose defaults moved, pinned back by overrides): the resolved
    # configuration is what must agree, not the overrides that spell it
    return {
        r["id"]: {
            **{k: v for k, v in r.items() if k != "overrides"},
            "train": current_form(r["train"]),
        }
        for r in defn["runs"]
    }


def prepare_folder(sw: Sweep, seeds: tuple[int, ...], out: Path) -> dict:
    """Write or check ``out/sweep.json``; returns the definition now in force.

    Another sweep's folder, or a run id whose configuration differs, is refused; the same sweep
    with more seeds extends the folder.
    """
    defn = sw.definition(seeds)
    path = out / "sweep.json"
    if path.exists():
        old = read_json(path)
        if old.get("sweep") != sw.name:
            raise PSSError(
                f"'{out}' holds sweep '{old.get('sweep')}', not '{sw.name}'; use another --out"
            )
        a, b = _comparable(old), _comparable(defn)
        clash = sorted(rid for rid in set(a) & set(b) if a[rid] != b[rid])
        if clash:
            raise PSSError(
                f"'{out}' holds sweep '{sw.name}' with a different definition of {clash[:3]}; "
                "use another --out"
            )
        merged_seeds = sorted(set(old["seeds"]) | set(seeds))
        defn = sw.definition(tuple(merged_seeds))
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, defn)
    return defn


def _status(out: Path) -> dict[str, dict]:
    p = out / "status.json"
    return read_json(p) if p.exists() else {}


def run_done(run_dir: Path) -> bool:
    return (run_dir / "done.json").exists()


def find_reusable(out: Path, run: dict) -> Path | None:
    """A finished run with the same configuration in a sibling sweep folder, if any."""
    from pss.learning.run_folder import learning_differences

    for cand in sorted(out.parent.glob(f"*/{run['id']}/done.json")):
        src = cand.parent
        if src.parent.resolve() == out.resolve():
            continue
        try:
            rec = read_json(src / "config.json")["train"]
            same = not learning_differences(rec, run["train"], resume=False)
        except (OSError, KeyError, TypeError, PSSError):
            continue
        if same:
            return src
    return None


def copy_summaries(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for name in SUMMARY_FILES:
        if (src / name).exists():
            shutil.copy2(src / name, dst / name)


# ---------------------------------------------------------------------------------- one run
def config_for(out: Path, run_id: str):
    """The :class:`TrainConfig` of ``run_id`` in the sweep folder ``out``."""
    from pss.learning.run_folder import config_from_record

    defn = read_json(out / "sweep.json")
    for r in defn["runs"]:
        if r["id"] == run_id:
            cfg = config_from_record(r["train"])
            return dataclasses.replace(cfg, run_dir=out / run_id, progress=False)
    raise PSSError(f"sweep folder '{out}' has no run '{run_id}'")


def run_one(out: Path, run_id: str) -> dict:
    """Train (or resume) one run of the sweep in this process; writes ``done.json``."""
    from pss.experiments.runner import train

    cfg = config_for(out, run_id)
    t0 = time.time()
    run_dir = train(cfg, base_eval_cache=out / "base-evals")
    rows = (run_dir / "evals.csv").read_text().splitlines()
    last = dict(zip(rows[0].split(","), rows[-1].split(","), strict=True)) if len(rows) > 1 else {}
    done = {
        "run": run_id,
        "final": last,
        "evaluations": len(rows) - 1,
        "wall_s_this_attempt": time.time() - t0,
    }
    write_json(run_dir / "done.json", done)
    return done


def _ray_task(out: str, run_id: str) -> dict[str, bytes]:
    """Ray: run one sweep entry where the task lands and return its small files."""
    out_p = Path(out)
    if not (out_p / "sweep.json").exists():  # another machine: work in a local copy
        raise PSSError(f"sweep folder '{out}' is not visible on this Ray node")
    run_one(out_p, run_id)
    d = out_p / run_id
    return {name: (d / name).read_bytes() for name in SUMMARY_FILES if (d / name).exists()}


# ---------------------------------------------------------------------------------- pools
class _Board:
    """Run states shared by the pool threads; ``status.json`` is rewritten on every change."""

    def __init__(self, out: Path, ids: list[str]) -> None:
        self.out, self.lock = out, threading.Lock()
        old = _status(out)
        self.s = {rid: {"state": "pending", "attempts": 0, **old.get(rid, {})} for rid in ids}
        for rid in ids:
            if run_done(out / rid):
                self.s[rid]["state"] = "done"
            elif self.s[rid]["state"] in ("running", "done"):
                self.s[rid]["state"] = "killed"  # a previous sweep process died with it running
        self.save()

    def set(self, rid: str, **kw: Any) -> None:
        with self.lock:
            self.s[rid].update(kw)
            self.save()

    def save(self) -> None:
        write_json(self.out / "status.json", self.s)

    def count(self, state: str) -> int:
        return sum(1 for v in self.s.values() if v["state"] == state)


def _last_line(path: Path) -> str:
    try:
        lines = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return "no log"
    errs = [x for x in lines if x.startswith("pss: error:") or "Error" in x]
    return (errs or lines or ["(no output)"])[-1].strip()[:300]


def _child_setup(parent: int):
    """What a run's process does before it starts (Linux): it gets SIGTERM when the sweep
    process dies, however it dies (``PR_SET_PDEATHSIG``), so a killed sweep leaves no orphan run
    writing into the folder while a rerun starts. SIGINT and SIGTERM get their default
    dispositions first: a sweep started in the background (``&``, ``nohup``, a script) inherits
    SIGINT as ignored, Python keeps an ignored SIGINT ignored, and neither the death signal nor
    the sweep's Ctrl-C forwarding would reach the run."""

    def setup() -> None:  # pragma: no cover - runs in the child between fork and exec
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
        if os.getppid() != parent:  # the sweep died before the death signal was armed
            os._exit(1)

    return setup


def _watch_parent() -> None:
    """In a run: stop like a Ctrl-C (SIGTERM -> KeyboardInterrupt, envs closed) when the sweep
    that started it goes away: by the death signal on Linux, by polling the parent elsewhere."""

    # one stop only (the sweep's SIGINT, the death signal and the poll below may all fire); the
    # training loop re-raises a swallowed one, and a hung cleanup is ended (pss.utils.stopping)
    # a run started from a background sweep (SIGINT ignored) keeps ignoring Ctrl-C
    background = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    stopping.install((signal.SIGTERM,) if background else (signal.SIGTERM, signal.SIGINT))
    parent = os.getppid()

    def poll() -> None:
        while True:
            time.sleep(2.0)
            if os.getppid() != parent:
                os.kill(os.getpid(), signal.SIGTERM)
                return

    threading.Thread(target=poll, name="pss-parent-watch", daemon=True).start()


def _local_pool(out: Path, todo: list[str], board: _Board, workers: int, bar) -> None:
    procs: dict[str, subprocess.Popen] = {}
    stop = threading.Event()

    def work(rid: str) -> None:
        if stop.is_set():
            return
        run_dir = out / rid
        run_dir.mkdir(parents=True, exist_ok=True)
        board.set(rid, state="running", attempts=board.s[rid]["attempts"] + 1, started=time.time())
        t0 = time.time()
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        with open(run_dir / "log.txt", "a") as log:
            p = subprocess.Popen(
                [sys.executable, "-m", "pss.experiments.sweep", str(out), rid],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,  # Ctrl-C reaches the sweep; it forwards it
                preexec_fn=_child_setup(os.getpid()) if sys.platform.startswith("linux") else None,
            )
            procs[rid] = p
            rc = p.wait()
        procs.pop(rid, None)
        wall = board.s[rid].get("wall_s", 0.0) + time.time() - t0
        if rc == 0 and run_done(run_dir):
            board.set(rid, state="done", wall_s=wall, error=None)
        elif stop.is_set():
            board.set(rid, state="killed", wall_s=wall)
        else:
            board.set(rid, state="failed", wall_s=wall, error=_last_line(run_dir / "log.txt"))
        bar.update(1)

    pool = cf.ThreadPoolExecutor(max_workers=workers)
    futures = [pool.submit(work, rid) for rid in todo]
    try:
        while not all(f.done() for f in futures):
            time.sleep(0.5)
            _postfix(bar, board)
        for f in futures:
            f.result()
    except BaseException:
        stop.set()
        for p in list(procs.values()):
            try:
                os.killpg(p.pid, signal.SIGINT)  # the runs stop like a Ctrl-C: envs closed
            except ProcessLookupError:
                pass
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _check_reachable(address: str) -> None:
    if address in ("auto", "local"):
        return
    hostport = address.split("://")[-1]
    host, _, port = hostport.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=5):
            pass
    except (OSError, ValueError) as e:
        raise PSSError(
            f"field 'ray_address': cannot reach a Ray cluster at '{address}' ({type(e).__name__}: "
            f"{e}); expected host:port of a running head node (ray start --head)"
        ) from None


def _ray_pool(out: Path, todo: list[str], board: _Board, args: SweepArgs, bar) -> None:
    try:
        import ray
    except ImportError as e:
        raise MissingExtraError("ray", "ray", "pss sweep --ray-address") from e
    _check_reachable(args.ray_address)
    try:
        ray.init(
            address=args.ray_address,
            ignore_reinit_error=True,
            log_to_driver=False,
            include_dashboard=False,
        )
    except Exception as e:  # noqa: BLE001 - ray raises many kinds; the user needs one line
        raise PSSError(
            f"field 'ray_address': Ray could not connect to '{args.ray_address}': {str(e).splitlines()[0]}"
        ) from None
    task = ray.remote(num_cpus=args.cpus_per_run, num_gpus=args.gpus_per_run, max_retries=0)(
        _ray_task
    )
    pending = {}
    for rid in todo:
        board.set(rid, state="running", attempts=board.s[rid]["attempts"] + 1, started=time.time())
        pending[task.remote(str(out.resolve()), rid)] = rid
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            _postfix(bar, board)
            for ref in ready:
                rid = pending.pop(ref)
                wall = time.time() - board.s[rid]["started"]
                try:
                    files = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - a task's failure is that run's error
                    msg = [x for x in str(e).splitlines() if x.strip()]
                    board.set(
                        rid, state="failed", wall_s=wall, error=(msg[-1] if msg else repr(e))[:300]
                    )
                else:
                    d = out / rid
                    d.mkdir(parents=True, exist_ok=True)
                    for name, data in files.items():
                        (d / name).write_bytes(data)
                    board.set(rid, state="done", wall_s=wall, error=None)
                bar.update(1)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        for rid in pending.values():
            board.set(rid, state="killed")
        raise


def _postfix(bar, board: _Board) -> None:
    bar.set_postfix_str(
        f"done {board.count('done')}, running {board.count('running')}, failed {board.count('failed')}"
    )
    bar.update(0)


# ---------------------------------------------------------------------------------- driver
def run_sweep(args: SweepArgs) -> dict[str, dict]:
    """Run (or resume) the sweep; returns the final status of every run asked for (the seeds,
    and the ``--runs`` arms where given; the others are only reused where a sibling has them)."""
    sw = sweep(args.name)
    seeds = tuple(args.seeds) if args.seeds else sw.seeds
    if args.workers is not None and args.workers < 1:
        raise PSSError(f"field 'workers' must be >= 1, got {args.workers}")
    names = [r.name for r in sw.runs]
    unknown = [n for n in args.runs or () if n not in names]
    if unknown:
        raise PSSError(
            f"field 'runs' must name runs of sweep {sw.name} ({', '.join(names)}), got "
            f"{', '.join(unknown)}"
        )
    out = check_output_dir(
        Path(args.out) if args.out is not None else Path("runs") / "sweeps" / sw.name, "out"
    )
    out.mkdir(parents=True, exist_ok=True)
    lock = _lock(out)
    defn = prepare_folder(sw, seeds, out)
    wanted = [
        r for r in defn["runs"] if r["seed"] in seeds and (not args.runs or r["name"] in args.runs)
    ]
    ids = [r["id"] for r in wanted]
    board = _Board(out, [r["id"] for r in defn["runs"]])
    for r in defn["runs"]:  # every run of these seeds, picked by --runs or not: copying is cheap
        if r["seed"] not in seeds or board.s[r["id"]]["state"] == "done" or not args.reuse:
            continue
        src = find_reusable(out, r)
        if src is not None:
            copy_summaries(src, out / r["id"])
            board.set(r["id"], state="done", reused_from=str(src), error=None)
    todo = [rid for rid in ids if board.s[rid]["state"] != "done"]
    bar = progress_bar(
        total=len(ids),
        initial=len(ids) - len(todo),
        desc=f"sweep {sw.name}",
        unit="run",
        disable=not args.progress,
    )
    try:
        if todo:
            if args.ray_address:
                _ray_pool(out, todo, board, args, bar)
            else:
                _local_pool(out, todo, board, args.workers or os.cpu_count() or 1, bar)
    finally:
        bar.close()
        lock.close()
    return {rid: board.s[rid] for rid in ids}


def _lock(out: Path):
    """An exclusive lock on the sweep folder for this process's lifetime (released at exit)."""
    import fcntl

    f = open(out / ".lock", "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise PSSError(f"another pss sweep is running in '{out}'; wait for it or stop it") from None
    return f


def summary_lines(status: dict[str, dict]) -> list[str]:
    lines = []
    for rid, st in status.items():
        extra = f" ({st['error']})" if st.get("error") else ""
        reused = f" (reused from {st['reused_from']})" if st.get("reused_from") else ""
        lines.append(f"{rid}: {st['state']}{reused}{extra}")
    return lines


def main(argv: list[str] | None = None) -> int:
    """``python -m pss.experiments.sweep OUT RUN_ID``: one run of a sweep (what the pool starts)."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m pss.experiments.sweep SWEEP_DIR RUN_ID", file=sys.stderr)
        return 2
    _watch_parent()
    try:
        done = run_one(Path(argv[0]), argv[1])
    except PSSError as e:
        print(f"pss: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pss: interrupted; the sweep resumes this run when rerun", file=sys.stderr)
        return 130
    print(json.dumps(done))
    return 0


class _TermAsInterrupt:
    """While the sweep runs, its first SIGTERM acts as a Ctrl-C (``KeyboardInterrupt``): the pool
    forwards the stop to every run, waits until each has checkpointed and ended its env workers,
    and marks it killed. Without it a ``kill`` (or a campaign script stopping the sweep) would end
    the sweep at once while its runs were still stopping, and a prompt rerun would find their
    folders in use. Later SIGTERMs are ignored: they would cut that wait short."""

    def __enter__(self) -> _TermAsInterrupt:
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            fired = threading.Event()

            def handler(signum, frame):
                if not fired.is_set():
                    fired.set()
                    raise KeyboardInterrupt

            self.previous = signal.signal(signal.SIGTERM, handler)
        return self

    def __exit__(self, *exc) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)


def run_sweep_command(args: SweepArgs) -> int:
    """``pss sweep``: run, print every run's state; exit 1 when a run failed, 130 when stopped
    (Ctrl-C or SIGTERM; a rerun resumes)."""
    with _TermAsInterrupt():
        status = run_sweep(args)
    print("\n".join(summary_lines(status)))
    if args.runs:
        sw = sweep(args.name)
        others = [rid for rid, *_ in sw.configs(tuple(args.seeds) if args.seeds else None)
                  if rid not in status]  # fmt: skip
        if others:
            print(f"{len(others)} run(s) not selected (--runs): {', '.join(others)}")
    failed = [rid for rid, st in status.items() if st["state"] == "failed"]
    if failed:
        print(
            f"pss: {len(failed)} run(s) failed: {', '.join(failed)}; rerun to retry",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
