"""Decode latency and throughput of the frozen generators (8 NFE).

Batch sizes 1, 4 (one query per training env) and 1856 (the probe's N(D+1) for N=64, D=28).
The baseline, timed in the same run, is DPPO's per-step sampler: the full ``DiffusionMLP.forward``
at every step (time embedding and observation encoder recomputed, input concatenated), which is
what DPPO's ``DiffusionModel`` does. PSS's sampler computes the step-invariant parts once.

    python benchmarks/decode.py [--device cpu|cuda] [--repeats 30] [--json out.json]
    python benchmarks/decode.py --device cuda --batches 1 4 16 64 256 1024 4096   # rows/s, with
        a column for the decode captured as one CUDA graph per batch size
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from pss.generators import (
    BackboneConfig,
    GeneratorConfig,
    SamplerConfig,
    architecture,
    make_generator,
)


def dppo_style_decode(gen, obs, noise):
    """Reference sampler: DPPO's loop, one full network forward per step."""
    net = gen.network
    b = obs.shape[0]
    x = noise.view(b, gen.horizon, gen.action_dim)
    with torch.no_grad():
        if gen.family == "diffusion":
            for k, t in enumerate(gen._ddim_t.tolist()):
                eps = net(x, torch.full((b,), t, device=obs.device), obs)
                x0 = ((x - gen._sqrt_1ma[k] * eps) / gen._sqrt_a[k]).clamp(-1, 1)
                eps = (x - gen._sqrt_a[k] * x0) / gen._sqrt_1ma[k]
                x = gen._sqrt_prev[k] * x0 + gen._sqrt_1mprev[k] * eps
        else:
            for k in range(gen.config.sampler.flow_steps):
                tau = torch.full((b,), k / gen.config.sampler.flow_steps, device=obs.device)
                x = x + gen._dt * net(x, tau, obs)
    return x.clamp(-1, 1)


def timeit(fn, repeats: int, sync) -> float:
    fn()
    sync()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        sync()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 4, 1856])
    ap.add_argument("--json", default=None, help="also write the rows as JSON here")
    args = ap.parse_args()
    dev = torch.device(args.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    rows = []
    for arch, obs_dim in (("lift", 19), ("square", 23)):
        a = architecture(arch)
        bb = BackboneConfig(
            obs_dim=obs_dim,
            time_dim=a["time_dim"],
            mlp_dims=a["mlp_dims"],
            cond_mlp_dims=a["cond_mlp_dims"],
        )
        for family in ("diffusion", "flow"):
            torch.manual_seed(0)
            gen = make_generator(
                GeneratorConfig(
                    family=family,
                    backbone=bb,
                    sampler=SamplerConfig(denoising_steps=a["denoising_steps"]),
                ),
                device=dev,
            )
            for b in args.batches:
                obs = torch.randn(b, obs_dim, device=dev).clamp(-1, 1)
                w = torch.randn(b, 28, device=dev)
                ours = timeit(lambda g=gen, o=obs, x=w: g.decode(o, x), args.repeats, sync)
                graphed = float("nan")
                if dev.type == "cuda":
                    gen.cuda_graphs = True
                    graphed = timeit(lambda g=gen, o=obs, x=w: g.decode(o, x), args.repeats, sync)
                    gdiff = float(
                        (gen.decode(obs, w) - (gen.__class__._decode(gen, obs, w))).abs().max()
                    )
                    assert gdiff < 1e-5, gdiff
                    gen.cuda_graphs = False
                ref = timeit(
                    lambda g=gen, o=obs, x=w: dppo_style_decode(g, o, x), args.repeats, sync
                )
                err = float(
                    (
                        gen.decode(obs, w).reshape(b, -1)
                        - dppo_style_decode(gen, obs, w).reshape(b, -1)
                    )
                    .abs()
                    .max()
                )
                rows.append(
                    dict(
                        arch=arch,
                        family=family,
                        batch=b,
                        pss_ms=ours * 1e3,
                        dppo_ms=ref * 1e3,
                        rows_per_s=b / ours,
                        graph_ms=graphed * 1e3,
                        graph_rows_per_s=b / graphed,
                        speedup=ref / ours,
                        max_abs_diff=err,
                    )
                )
    print(
        f"device: {dev} ({torch.cuda.get_device_name(dev) if dev.type == 'cuda' else 'CPU'}), "
        f"torch {torch.__version__}, threads {torch.get_num_threads()}, 8 NFE, median of {args.repeats}"
    )
    graphs = dev.type == "cuda"
    hdr = "| arch | family | batch | PSS ms | DPPO-loop ms | PSS rows/s | speed-up | max |diff| |"
    if graphs:
        hdr += " CUDA graph ms | CUDA graph rows/s |"
    print(hdr)
    print("|" + "---|" * (10 if graphs else 8))
    for r in rows:
        line = (
            f"| {r['arch']} | {r['family']} | {r['batch']} | {r['pss_ms']:.3f} | {r['dppo_ms']:.3f} | "
            f"{r['rows_per_s']:,.0f} | {r['speedup']:.2f}x | {r['max_abs_diff']:.1e} |"
        )
        if graphs:
            line += f" {r['graph_ms']:.3f} | {r['graph_rows_per_s']:,.0f} |"
        print(line)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
