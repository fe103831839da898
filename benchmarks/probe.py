"""Probe time for N = 64 states, D = 28, 8 NFE (a Lift-shaped DPPO backbone, diffusion and flow):
PSS's batched probe (all N (D + 1) decodes in large batches) against a naive loop that decodes
one perturbation at a time, measured in the same run; both give the same Gram matrix.

``--methods`` prints instead the probe methods (``pss probe --method``) side by side at
D in {28, 256, 1600}: decodes, seconds, the method's own E(k), the reference's energy captured
by the method's top k (``tr(V_k^T C V_k) / tr(C)`` with the fd Gram C, against fd's own E(k)),
and the largest principal angle between the method's top k and fd's. D = 28 is the shipped Can
diffusion base; D = 256 (16 x 16) and D = 1600 (50 x 32, pi0's noise) are untrained DPPO
backbones of that chunk shape (256 x 3), so their spectra are not a trained policy's; D = -1600
in ``--dims`` is a linear response as steep as a trained base's, the same at every state.

    python benchmarks/probe.py [--device cpu] [--threads 2]
    python benchmarks/probe.py --methods [--n 16] [--k 8] [--directions 64] [--dims 28 256 1600]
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


class _SteepLinear:
    """``f(s, w) = clamp(M w)`` with ``M [D, D]`` of singular values ``0.9^i``: a response as
    steep as a trained base's (E(8) about 0.82), the same at every state (the sketch's best
    case: its least-squares pull-back is exact there)."""

    def __init__(self, d: int) -> None:
        from pss.observation import ObservationSpec

        rng = np.random.default_rng(0)
        U, _ = np.linalg.qr(rng.normal(size=(d, d)))
        V, _ = np.linalg.qr(rng.normal(size=(d, d)))
        self.M = torch.tensor(U @ np.diag(0.02 * 0.9 ** np.arange(d)) @ V.T, dtype=torch.float32)
        self.obs_dim, self.noise_dim, self.horizon, self.action_dim = 32, d, 50, d // 50
        self.device, self.observation_spec = torch.device("cpu"), ObservationSpec.state(32)

    def decode(self, obs, noise):
        w = torch.as_tensor(noise, dtype=torch.float32)
        return (w @ self.M.T).clamp(-1, 1).view(-1, self.horizon, self.action_dim)


def _base(d: int, dev):
    """The D = 28 shipped Can base, an untrained backbone of chunk H x A = D, or (``-1600``)
    the steep linear response of :class:`_SteepLinear`."""
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    if d < 0:
        return _SteepLinear(-d)
    if d == 28:
        return load_generator(builtin_checkpoint("robomimic-can", "diffusion"), dev)
    h, a = {256: (16, 16), 1600: (50, 32)}[d]
    torch.manual_seed(0)
    bb = BackboneConfig(obs_dim=32, horizon=h, action_dim=a, mlp_dims=(256, 256, 256))
    return make_generator(GeneratorConfig(family="diffusion", backbone=bb), device=dev)


def methods_table(args, dev) -> None:
    print(
        f"device {dev}, torch {torch.__version__}, {args.threads} threads; N={args.n} random "
        f"states in [-1, 1], k={args.k}, sketch directions={args.directions}, delta=0.05"
    )
    print(
        "| D | method | decodes | s | E(k) (own) | fd energy in its top k / fd E(k) | "
        "largest principal angle to fd top k (deg) |"
    )
    print("|---|---|---|---|---|---|---|")
    for d in args.dims:
        gen = _base(d, dev)
        rng = np.random.default_rng(0)
        states = torch.tensor(rng.uniform(-1, 1, (args.n, gen.obs_dim)), dtype=torch.float32)
        w = torch.tensor(rng.normal(size=(args.n, abs(d))), dtype=torch.float32)
        ref = None
        methods = ("fd", "sketch") if d < 0 else ("fd", "jacobian", "sketch")
        for method in methods:
            t = time.perf_counter()
            spec = response_spectrum(
                gen, states, w, 0.05, method=method, k=args.k, directions=args.directions
            )
            secs = time.perf_counter() - t
            ref = ref or spec
            V = spec.eigenvectors[:, : args.k]
            C = ref.gram
            captured = np.trace(V.T @ C @ V) / np.trace(C)
            cos = np.linalg.svd(V.T @ ref.eigenvectors[:, : args.k], compute_uv=False)
            angle = float(np.degrees(np.arccos(np.clip(cos.min(), -1, 1))))
            print(
                f"| {d if d > 0 else f'{-d} (steep linear)'} | {method} | {spec.meta['decodes']:,} | {secs:.2f} | "
                f"{spec.energy_at(args.k):.3f} | {captured:.3f} / {ref.energy_at(args.k):.3f} | "
                f"{angle:.1f} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--methods", action="store_true", help="the probe methods' table instead")
    ap.add_argument("--n", type=int, default=16, help="probe states of the methods' table")
    ap.add_argument("--k", type=int, default=8, help="controlled directions compared")
    ap.add_argument("--directions", type=int, default=64, help="sketch directions per state")
    ap.add_argument("--dims", type=int, nargs="*", default=[28, 256, 1600], help="D of the rows")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    if args.methods:
        methods_table(args, dev)
        return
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
