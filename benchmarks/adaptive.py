"""What a state-adaptive basis costs (docs/adaptive.md): decodes and milliseconds per vector
step of 4 envs for each ``--adapt`` variant beside the global basis, measured in the same run on
the same observations, and what that makes per ``fetch-adaptive`` run.

One vector step is the latent map (``z [4, k] -> w [4, D]``) and the decode of the chunks, what
training and evaluation do once per step. ``cluster`` adds the nearest-centroid lookup, ``local``
the state's own probe at every decode (``m (D + 1)`` decodes per state by finite differences, or
``m D`` forward-mode dual decodes by ``jacobian``), ``reprobe`` one probe of ``adapt_states``
replay states every ``adapt_every`` env steps, spread over the vector steps between two. One-time
costs (the clusters' probe rollouts and responses) are timed once.

    python benchmarks/adaptive.py [--task fetch-pick-place] [--family flow] [--horizon 8]
        [--repeats 30] [--threads 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
import torch


def _time(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--task", default="fetch-pick-place")
    ap.add_argument("--family", default="flow")
    ap.add_argument("--horizon", type=int, default=8, help="base_horizon (0: the H = 4 base)")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--n-envs", type=int, default=4)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from pss.experiments.sweeps import sweep
    from pss.learning.build import fit_cluster_file, load_base, state_basis
    from pss.learning.config import TrainConfig
    from pss.learning.reprobe import Reprobe, reprobed_basis
    from pss.steering.basis import make_basis
    from pss.steering.latent_map import LatentMap
    from pss.steering.measure import probe_states
    from pss.steering.probe import response_spectrum

    run = sweep("fetch-adaptive").configs((0,))[0][3]  # the sweep's schedule and defaults
    cfg = TrainConfig(
        task=args.task,
        family=args.family,  # type: ignore[arg-type]
        base_horizon=args.horizon or None,
        k=8,
        adapt_states=run.adapt_states,
        adapt_every=run.adapt_every,
        adapt_clusters=run.adapt_clusters,
        adapt_local_draws=run.adapt_local_draws,
        n_envs=args.n_envs,
    )
    gen, _ = load_base(cfg, torch.device("cpu"))
    H, D, B = gen.horizon, gen.noise_dim, args.n_envs
    states = probe_states(gen, cfg.task, 64, seed=0)
    spectrum = response_spectrum(
        gen, states, np.random.default_rng(0).standard_normal((64, D)).astype(np.float32)
    )
    basis = make_basis(spectrum, cfg.k)
    obs = states[:B]
    z = np.random.default_rng(1).uniform(-1, 1, (B, cfg.k)).astype(np.float32)

    import tempfile
    from pathlib import Path

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        fit_cluster_file(dataclasses.replace(cfg, adapt="cluster"), gen, basis, Path(tmp))
        cluster_fit_s = time.perf_counter() - t0
        for name, adapt, method in (
            ("global", "global", "fd"),
            ("cluster", "cluster", "fd"),
            ("local (fd)", "local", "fd"),
            ("local (jacobian)", "local", "jacobian"),
        ):
            c = dataclasses.replace(cfg, adapt=adapt, probe_method=method)
            sb = state_basis(c, gen, basis, Path(tmp))
            latent = LatentMap(gen, basis, c.bound, 0, sb)
            s = _time(lambda latent=latent: gen.decode(obs, latent(z, obs)), args.repeats)
            per_state = {"global": 0, "cluster": 0}.get(adapt)
            if per_state is None:
                m = c.adapt_local_draws
                per_state = m * (D + 1) if method == "fd" else m * D
            rows.append((name, B + B * per_state, s, 0.0))
    # the re-probe: one probe of adapt_states replay states, every adapt_every env steps
    rp = Reprobe(cfg.adapt_every, cfg.adapt_states, cfg.probe_delta, "fd", 0)
    replay_obs = torch.as_tensor(
        probe_states(gen, cfg.task, cfg.adapt_states, seed=1), dtype=torch.float32
    )
    t0 = time.perf_counter()
    reprobed_basis(gen, replay_obs, basis, rp)
    reprobe_s = time.perf_counter() - t0
    between = cfg.adapt_every / (B * H)  # vector steps between two re-probes (whole chunks)
    glob_s = rows[0][2]
    rows.insert(
        1,
        (
            "reprobe",
            B + cfg.adapt_states * (D + 1) / between,
            glob_s + reprobe_s / between,
            reprobe_s,
        ),
    )

    train_steps = run.total_env_steps / (B * H)
    evals = run.total_env_steps // run.eval_every + 1 + 1  # with the frozen base's
    eval_steps = evals * run.eval_episodes * int(np.ceil(50 / H)) / B  # at most 50 steps each
    print(
        f"{cfg.task}, {cfg.family} H = {H} (D = {D}), k = {cfg.k}, {B} envs, one torch thread; "
        f"per run: {train_steps:.0f} training vector steps and at most {eval_steps:.0f} "
        f"evaluation vector steps ({evals} evaluations of {run.eval_episodes} episodes)"
    )
    print()
    print(
        "| basis | decodes per vector step | ms per vector step | ratio to global | "
        "one-time s | s per run (training + evaluations, at most) |"
    )
    print("|---|---|---|---|---|---|")
    for name, decodes, s, once in rows:
        extra = cluster_fit_s if name == "cluster" else 0.0
        # re-probes happen during training only; the evaluations decode as the global basis does
        per_run = (
            s * train_steps + glob_s * eval_steps
            if name == "reprobe"
            else s * (train_steps + eval_steps) + extra
        )
        once_txt = (
            f"{extra:.1f}" if name == "cluster" else f"{once:.2f} per re-probe" if once else "0"
        )
        print(
            f"| {name} | {decodes:.0f} | {1e3 * s:.2f} | {s / glob_s:.2f} | {once_txt} | "
            f"{per_run:.0f} |"
        )
    gen.close()


if __name__ == "__main__":
    main()
