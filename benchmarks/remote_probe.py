"""The probe of a served pi0-layout policy at D = 1600, through the wire: round trips, decodes,
seconds and the basis's error, per method and request batching, in one run.

The server is the stand-in of docs/remote-policies.md (``pss.remote.openpi_style``: openpi's
server behaviour, the LIBERO keys, noise and actions [50, 32]) around the built-in visual Fetch
flow base, reached through the shipped map ``fetch-pi0-libero``; the probe states are frozen-base
rollout states of the simulated Fetch task, with their 64 px camera frames. Rows:

- ``fd``, one request per decode: what ``RemoteGenerator`` sent before requests carried batches
  (the baseline);
- ``fd``, ``--batch`` noises of one state per request;
- ``sketch`` with ``N x directions = --pooled x D`` (docs/remote-policies.md), batched.

Each row gives the requests, decodes and seconds, the fd Gram's energy captured by the row's top
k (``tr(V_k^T C V_k) / tr(C)``, against fd's own E(k)), the largest principal angle to fd's top
k, and the share of the top k on the 16 noise coordinates the base reads (fd: 1.000).

    MUJOCO_GL=egl python benchmarks/remote_probe.py [--n 16] [--k 8] [--batch 64] [--pooled 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from pss.generators import load_generator
from pss.remote.generator import RemoteGenerator
from pss.remote.obs_map import ObservationMap
from pss.remote.openpi_style import OpenpiStyleServer, Pi0LayoutPolicy, with_noise_from_request
from pss.steering.measure import probe_states
from pss.steering.probe import response_spectrum

BASE = Path(__file__).resolve().parents[1] / "src/pss/assets/bases/fetch-pick-place_flow_visual.pt"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=16, help="probe states N")
    ap.add_argument("--k", type=int, default=8)
    ap.add_argument("--batch", type=int, default=64, help="noises per request (batched rows)")
    ap.add_argument("--pooled", type=float, default=4.0, help="sketch: N x directions / D")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    base = load_generator(BASE)
    policy = Pi0LayoutPolicy(base)
    srv = OpenpiStyleServer(with_noise_from_request(policy)).start()
    shipped = ObservationMap.load("fetch-pi0-libero")
    gens = {
        b: RemoteGenerator(srv.url, obs_map=dataclasses.replace(shipped, noise_batch=b))
        for b in (1, args.batch)
    }
    try:
        gen = gens[args.batch]
        states = probe_states(gen, "fetch-pick-place", args.n, seed=0, n_envs=2)
        w = torch.randn(args.n, gen.noise_dim, generator=torch.Generator().manual_seed(0))
        d, k = gen.noise_dim, args.k
        directions = int(np.ceil(args.pooled * d / args.n))
        live = np.zeros((50, 32), bool)
        live[:4, :4] = True
        rows, ref = [], None
        for name, b, method in (
            ("fd, one request per decode", 1, "fd"),
            (f"fd, {args.batch} noises per request", args.batch, "fd"),
            (f"sketch, {directions} directions, {args.batch} per request", args.batch, "sketch"),
        ):
            calls0, t0 = policy.calls, time.perf_counter()
            spec = response_spectrum(
                gens[b], states, w, method=method, k=k, directions=directions, max_batch=4096
            )
            sec = time.perf_counter() - t0
            if ref is None:
                ref = spec
            rows.append((name, policy.calls - calls0, spec, sec))
        C, Vf = ref.gram, ref.eigenvectors[:, :k]
        print(
            f"pi0-layout stand-in (visual Fetch flow base), D = {d}, N = {args.n}, k = {k}, "
            f"through the wire on {torch.get_num_threads()} thread(s)\n"
        )
        print(
            "| probe | requests | decodes | seconds | E(k) of fd's Gram captured / fd's own | "
            "largest angle to fd top k (deg) | top-k share on the 16 live coordinates |"
        )
        print("|---|---|---|---|---|---|---|")
        base_sec = rows[0][3]
        for name, req, spec, sec in rows:
            V = spec.eigenvectors[:, :k]
            captured = np.trace(V.T @ C @ V) / np.trace(C)
            cos = np.linalg.svd(Vf.T @ V, compute_uv=False)
            angle = float(np.degrees(np.arccos(np.clip(cos.min(), -1, 1))))
            share = (V.reshape(50, 32, k)[live] ** 2).sum(0).mean()
            decodes = spec.meta.get("decodes", args.n * (d + 1))
            print(
                f"| {name} | {req:,} | {decodes:,} | {sec:.1f} ({base_sec / sec:.1f}x) | "
                f"{captured:.3f} / {ref.energy_at(k):.3f} | {angle:.1f} | {share:.3f} |"
            )
    finally:
        for g in gens.values():
            g.close()
        srv.stop()


if __name__ == "__main__":
    main()
