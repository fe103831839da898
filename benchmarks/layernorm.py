"""Ensemble LayerNorm on the CPU: three ways to normalize [n, batch, dim] with per-member affine.

Forward + backward of one layer, one thread, median of 5 rounds (rows taking turns), in CPU time:
- ``x[e]`` per member through ``F.layer_norm`` with its affine (the select's backward zero-fills a
  whole-ensemble gradient per member);
- ``unbind`` per member through ``F.layer_norm`` (what ``EnsembleLayerNorm`` does);
- one ``F.layer_norm`` without affine, then ``* w + b`` on the ensemble.

    python benchmarks/layernorm.py [--n 2] [--batch 256] [--dim 256] [--reps 300]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch.nn.functional as F


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--dim", type=int, default=256)
    ap.add_argument("--reps", type=int, default=300)
    a = ap.parse_args()
    torch.set_num_threads(1)
    n, d = a.n, a.dim
    w = torch.ones(n, 1, d, requires_grad=True)
    b = torch.zeros(n, 1, d, requires_grad=True)
    x = torch.randn(n, a.batch, d, requires_grad=True)
    g = torch.randn(n, a.batch, d)

    def select():
        return torch.stack([F.layer_norm(x[e], (d,), w[e, 0], b[e, 0]) for e in range(n)])

    def unbind():
        ws, bs = w.view(n, d).unbind(0), b.view(n, d).unbind(0)
        return torch.stack(
            [F.layer_norm(xe, (d,), we, be) for xe, we, be in zip(x.unbind(0), ws, bs, strict=True)]
        )

    def plain_then_affine():
        return F.layer_norm(x, (d,)) * w + b

    ways = {
        "x[e] per member (before)": select,
        "unbind per member (EnsembleLayerNorm)": unbind,
        "one layer_norm, then * w + b": plain_then_affine,
    }
    ref = select()
    for f in ways.values():
        torch.testing.assert_close(f(), ref)
    times: dict[str, list[float]] = {k: [] for k in ways}
    for _ in range(5):
        for k, f in ways.items():
            t = time.thread_time()
            for _ in range(a.reps):
                f().backward(g)
            times[k].append((time.thread_time() - t) / a.reps * 1e6)
    base = statistics.median(times["x[e] per member (before)"])
    print(
        f"torch {torch.__version__}, 1 thread, [{n}, {a.batch}, {d}], forward + backward, median of 5"
    )
    print()
    print("| way | µs | vs x[e] |")
    print("|---|---|---|")
    for k, v in times.items():
        m = statistics.median(v)
        print(f"| {k} | {m:.0f} | {base / m:.2f}x |")


if __name__ == "__main__":
    main()
