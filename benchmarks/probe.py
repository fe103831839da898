"""Probe time for N = 64 states, D = 28, 8 NFE (a Lift-shaped DPPO backbone, diffusion and flow):
PSS's batched probe (all N (D + 1) decodes in large batches) against a naive loop that decodes
one perturbation at a time, measured in the same run; both give the same Gram matrix.

    python benchmarks/probe.py [--device cpu] [--threads 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pss.generators import BackboneConfig, GeneratorConfig, make_generator
from pss.steering.probe import response_spectrum


def naive_gram(gen, states, w, delta):
    n, d = w.shape
    C = torch.zeros(d, d, dtype=torch.float64)
    for j in range(n):
        s = states[j : j + 1]
        f0 = gen.decode(s, w[j : j + 1]).reshape(-1).double()
        R = torch.zeros(d, f0.numel(), dtype=torch.float64)
        for i in range(d):
            wi = w[j : j + 1].clone()
            wi[0, i] += delta
            R[i] = (gen.decode(s, wi).reshape(-1).double() - f0) / delta
        C += R @ R.T
    return (C / n).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    print(
        f"device {dev}, torch {torch.__version__}, {args.threads} threads; N=64, D=28, 8 NFE, 1856 decodes"
    )
    print("| family | batched probe s | naive loop s | speed-up | max |C diff| |")
    print("|---|---|---|---|---|")
    for family in ("diffusion", "flow"):
        torch.manual_seed(0)
        gen = make_generator(
            GeneratorConfig(family=family, backbone=BackboneConfig(obs_dim=19)), device=dev
        )
        rng = np.random.default_rng(0)
        states = torch.tensor(rng.uniform(-1, 1, (64, 19)), dtype=torch.float32, device=dev)
        w = torch.tensor(rng.normal(size=(64, 28)), dtype=torch.float32, device=dev)
        response_spectrum(gen, states[:2], w[:2])  # warm-up
        t = time.perf_counter()
        spec = response_spectrum(gen, states, w, 0.05)
        fast = time.perf_counter() - t
        t = time.perf_counter()
        C = naive_gram(gen, states, w, 0.05)
        slow = time.perf_counter() - t
        print(
            f"| {family} | {fast:.3f} | {slow:.2f} | {slow / fast:.1f}x | {np.abs(C - spec.gram).max():.1e} |"
        )


if __name__ == "__main__":
    main()
