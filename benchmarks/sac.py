"""SAC update throughput: PSS's learner against Stable-Baselines3's SAC at identical networks,
and against the device's own matmul rate, all measured in one run.

Rows, for each network width (256 x 3 and 2048 x 3 by default):
- SB3 SAC with ReLU, and with Tanh (SB3 has no LayerNorm);
- ours, eager and compiled (torch.compile of the gradient step; CUDA graphs on a GPU), with
  ReLU and with Tanh (identical networks to SB3's), and with the default LayerNorm + Tanh trunk;
- a plain matmul of the update's shapes, so each row reports the share of the measured matmul
  rate that its update's matmuls reach (matmul FLOPs per update / update time / matmul rate).

Everything: observation 28, action 8 (a PSS z for k = 8), batch 256, twin critics, automatic
temperature, the same replay contents. On the CPU the rates are also measured in CPU time of the
one learner thread (``time.thread_time``), which a busy shared machine disturbs far less than
the wall clock; the ratios use the CPU-time rates there.

Each row is timed ``--rounds`` times, the rows taking turns (round-robin), and the median is
shown, so a burst of load on the shared machine hits every implementation alike.

    python benchmarks/sac.py [--device cpu|cuda] [--widths 256 2048] [--updates 300] [--threads 1]
                             [--rounds 3] [--pixel-sizes 64] [--pixel-only]

A last table puts pixel SAC (observation 28 + one 64 x 64 camera, the default image encoder,
random shift) and SAC on a visual base's frozen image features (observation 28 + 64 features,
``--sac-image-encoder base``) beside the state SAC at 256 x 3, in the same run; a pixel row
times a twentieth of --updates on a CPU.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch

OBS, ACT, BATCH = 28, 8, 256


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


class Timer:
    """Wall seconds and CPU seconds of this thread."""

    def __init__(self, device: str) -> None:
        self.device = device

    def __enter__(self):
        _sync(self.device)
        self.w, self.c = time.perf_counter(), time.thread_time()
        return self

    def __exit__(self, *exc):
        _sync(self.device)
        self.wall, self.cpu = time.perf_counter() - self.w, time.thread_time() - self.c


def update_matmul_flops(hidden: tuple[int, ...]) -> float:
    """Matmul FLOPs of one SAC gradient step (twin critics), counted from the layer shapes:
    actor forward for s' and s, its backward (2x forward); target critics forward; critics
    forward + backward (3x); critics forward + input-gradient backward for the actor loss (2x)."""

    def fwd(dims: list[int]) -> float:
        return sum(2.0 * BATCH * a * b for a, b in zip(dims[:-1], dims[1:], strict=True))

    actor = fwd([OBS, *hidden, 2 * ACT])
    critic = 2 * fwd([OBS + ACT, *hidden, 1])
    return 4 * actor + 6 * critic


def matmul_rate(hidden: tuple[int, ...], device: str, reps: int = 30) -> float:
    """FLOP/s of plain [B, h] x [h, h] matmuls (the update's dominant shape) on this device."""
    h = hidden[0]
    a = torch.randn(2, BATCH, h, device=device)
    b = torch.randn(2, h, h, device=device)
    for _ in range(3):
        torch.bmm(a, b)
    with Timer(device) as t:
        for _ in range(reps):
            torch.bmm(a, b)
    secs = t.cpu if device == "cpu" else t.wall
    return reps * 2 * 2 * BATCH * h * h / secs


def bench_ours(
    updates: int, device: str, hidden, activation: str, layernorm: bool, compile_: bool, data
) -> tuple[float, float]:
    from pss.observation import ObservationSpec
    from pss.rl import SAC, ReplayBuffer, SACConfig

    if compile_:
        # a fresh compilation per row: dynamo guards on each optimizer object, and rows that
        # reuse the process would otherwise hit its recompile limit and fall back to eager
        torch._dynamo.reset()
    sac = SAC(
        ObservationSpec.state(OBS),
        ACT,
        1.0,
        SACConfig(
            hidden=hidden,
            activation=activation,
            layernorm=layernorm,
            batch_size=BATCH,
            target_entropy=None,
            compile="on" if compile_ else "off",
        ),
        device=device,
    )
    rb = ReplayBuffer(len(data[0]), ObservationSpec.state(OBS), ACT, device)
    rb.add(*data)
    for _ in range(2):  # warm-up (and compilation)
        sac.update(rb.sample(5, BATCH, sac.rng))
    chunk = 50
    with Timer(device) as t:
        done = 0
        while done < updates:
            n = min(chunk, updates - done)
            sac.update(rb.sample(n, BATCH, sac.rng))
            done += n
    return updates / t.wall, updates / t.cpu


BASE_FEATURES = 64
"""Width of the shipped visual base's image features (what SAC observes with
``--sac-image-encoder base``)."""


def bench_pixel(
    updates: int, device: str, size: int | str | None, n: int = 2_000
) -> tuple[float, float]:
    """Pixel SAC (pss.rl.encoders' default image encoder, random shift on) at 256 x 3 LayerNorm +
    Tanh: the state of width OBS and one ``size`` x ``size`` camera (``None``: the state only;
    ``"features"``: the state and a visual base's frozen image features of the frame, stored in
    the replay in place of it)."""
    from pss.observation import Feature, ObservationSpec
    from pss.rl import SAC, ReplayBuffer, SACConfig

    features = size == "features"
    if features:
        spec = ObservationSpec(state=Feature((OBS,)), **{"features.cam": Feature((BASE_FEATURES,))})
        size = None
    else:
        spec = (
            ObservationSpec.state(OBS)
            if size is None
            else ObservationSpec.state(OBS).with_camera("cam", size)
        )
    cfg = SACConfig(hidden=(256, 256, 256), batch_size=BATCH, target_entropy=None, compile="off")
    sac = SAC(spec, ACT, 1.0, cfg, device=device)
    rb = ReplayBuffer(n, spec, ACT, device)
    rng = np.random.default_rng(1)
    obs = {"state": rng.normal(size=(n, OBS)).astype(np.float32)}
    nxt = {"state": rng.normal(size=(n, OBS)).astype(np.float32)}
    if features:
        obs["features.cam"] = rng.normal(size=(n, BASE_FEATURES)).astype(np.float32)
        nxt["features.cam"] = rng.normal(size=(n, BASE_FEATURES)).astype(np.float32)
    if size is not None:
        # frames of one stream: each next frame is the following observation (stored once)
        frames = rng.integers(0, 256, (n + 1, size, size, 3), dtype=np.uint8)
        obs["image.cam"], nxt["image.cam"] = frames[:-1], frames[1:]
    for i in range(0, n, 100):  # in rows of 100, as envs add them
        sl = slice(i, i + 100)
        rb.add(
            {k: v[sl] for k, v in obs.items()},
            rng.uniform(-1, 1, (100, ACT)).astype(np.float32),
            rng.normal(size=100).astype(np.float32),
            {k: v[sl] for k, v in nxt.items()},
            np.zeros(100, np.float32),
        )
    sac.update(rb.sample(2, BATCH, sac.rng))  # warm-up
    with Timer(device) as t:
        done = 0
        while done < updates:
            k = min(10, updates - done)
            sac.update(rb.sample(k, BATCH, sac.rng))
            done += k
    return updates / t.wall, updates / t.cpu


def pixel_table(args) -> None:
    """Pixel SAC beside the state SAC at the same networks, in one run (rows take turns)."""
    cpu = args.device == "cpu"
    sizes = [None, "features", *args.pixel_sizes]
    ups = {None: args.updates, "features": args.updates}
    ups.update({s: max(5, args.updates // 20) if cpu else args.updates for s in args.pixel_sizes})
    timings: dict = {s: [] for s in sizes}
    for _ in range(max(1, args.rounds)):
        for s in sizes:
            timings[s].append(bench_pixel(ups[s], args.device, s))
    print()
    print(f"| 256x3, LayerNorm + Tanh, batch {BATCH} | observation | updates/s | ratio to state |")
    print("|---|---|---|---|")
    med = {
        s: (float(np.median([t[0] for t in ts])), float(np.median([t[1] for t in ts])))
        for s, ts in timings.items()
    }
    ref = med[None][1] if cpu else med[None][0]
    for s in sizes:
        wall, c = med[s]
        r = c if cpu else wall
        if s is None:
            what, who = f"state {OBS}", "ours, state SAC"
        elif s == "features":
            what = f"state {OBS} + the base's {BASE_FEATURES} image features"
            who = "ours, SAC on base features"
        else:
            what, who = f"state {OBS} + camera {s}x{s} (random shift)", "ours, pixel SAC"
        shown = f"{r:.1f} ({wall:.1f})" if cpu else f"{r:.1f}"
        print(f"| {who} | {what} | {shown} | {r / ref:.3f} |")


def bench_sb3(updates: int, device: str, hidden, activation: str, data) -> tuple[float, float]:
    import gymnasium as gym
    from stable_baselines3 import SAC as SB3SAC

    class Dummy(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (ACT,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(OBS, np.float32), {}

        def step(self, a):
            return np.zeros(OBS, np.float32), 0.0, False, False, {}

    act_fn = {"ReLU": torch.nn.ReLU, "Tanh": torch.nn.Tanh}[activation]
    model = SB3SAC(
        "MlpPolicy",
        Dummy(),
        batch_size=BATCH,
        buffer_size=len(data[0]),
        learning_starts=0,
        policy_kwargs={"net_arch": list(hidden), "activation_fn": act_fn},
        device=device,
        seed=0,
        verbose=0,
    )
    obs, act, rew, nxt, done = data
    for i in range(len(obs)):
        model.replay_buffer.add(
            obs[i : i + 1], nxt[i : i + 1], act[i : i + 1], rew[i : i + 1], done[i : i + 1], [{}]
        )
    model._setup_learn(total_timesteps=1)
    model.train(gradient_steps=5, batch_size=BATCH)
    with Timer(device) as t:
        model.train(gradient_steps=updates, batch_size=BATCH)
    return updates / t.wall, updates / t.cpu


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--updates",
        type=int,
        default=300,
        help="gradient steps timed per row (2048 x 3 on a CPU: a tenth)",
    )
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--widths", type=int, nargs="+", default=[256, 2048])
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--no-compile", action="store_true", help="skip the compiled rows")
    ap.add_argument("--no-sb3", action="store_true")
    ap.add_argument("--rounds", type=int, default=3, help="timings per row (median shown)")
    ap.add_argument(
        "--pixel-sizes", type=int, nargs="*", default=[64], help="camera sides of the pixel rows"
    )
    ap.add_argument("--pixel-only", action="store_true", help="only the pixel-SAC table")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    n = 20_000
    data = (
        rng.normal(size=(n, OBS)).astype(np.float32),
        rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, OBS)).astype(np.float32),
        (rng.random(n) < 0.02).astype(np.float32),
    )
    if args.pixel_only:
        torch.set_num_threads(args.threads)
        print(f"device {args.device}, torch {torch.__version__}, {args.threads} thread(s)")
        pixel_table(args)
        return
    cpu = args.device == "cpu"
    name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "CPU"
    print(
        f"device {args.device} ({name}), torch {torch.__version__}, {args.threads} thread(s), batch {BATCH}, twin critics; "
        f"rates in updates/s of {'CPU time of the learner thread (wall in brackets)' if cpu else 'wall time'}"
    )
    print()
    print(
        "| network | implementation | activation | updates/s | vs SB3, same network | share of matmul rate |"
    )
    print("|---|---|---|---|---|---|")
    for w in args.widths:
        hidden = (w,) * args.depth
        ups = args.updates if (w <= 512 or not cpu) else max(10, args.updates // 10)
        flops = update_matmul_flops(hidden)
        rate = matmul_rate(hidden, args.device)
        jobs = []  # (label, activation shown, reference activation, timing function)
        if not args.no_sb3:
            for act in ("ReLU", "Tanh"):
                jobs.append(
                    (
                        "Stable-Baselines3 SAC",
                        act,
                        act,
                        lambda a=act, u=ups, h=hidden: bench_sb3(u, args.device, h, a, data),
                    )
                )
        variants = [
            ("ours, eager", "ReLU", False, False),
            ("ours, eager", "Tanh", False, False),
            ("ours, eager", "LayerNorm + Tanh (default)", True, False),
        ]
        if not args.no_compile:
            variants += [
                ("ours, compiled", "ReLU", False, True),
                ("ours, compiled", "Tanh", False, True),
                ("ours, compiled", "LayerNorm + Tanh (default)", True, True),
            ]
        for label, act, ln, comp in variants:
            base_act = "Tanh" if "Tanh" in act else "ReLU"
            jobs.append(
                (
                    label,
                    act,
                    base_act,
                    lambda a=base_act, ln=ln, c=comp, u=ups, h=hidden: bench_ours(
                        u, args.device, h, a, ln, c, data
                    ),
                )
            )
        timings: list[list[tuple[float, float]]] = [[] for _ in jobs]
        for _ in range(max(1, args.rounds)):
            for i, (*_, fn) in enumerate(jobs):
                timings[i].append(fn())
        rows = []
        sb3 = {}
        for (label, act, ref, _), ts in zip(jobs, timings, strict=True):
            med = (float(np.median([t[0] for t in ts])), float(np.median([t[1] for t in ts])))
            if label.startswith("Stable"):
                sb3[act] = med
            rows.append((label, act, med, ref))
        for label, act, (wall, cpu_r), ref in rows:
            r = cpu_r if cpu else wall
            ref_r = (sb3[ref][1] if cpu else sb3[ref][0]) if ref in sb3 else math.nan
            share = r * flops / rate
            shown = f"{r:.1f} ({wall:.1f})" if cpu else f"{r:.1f}"
            print(
                f"| {w}x{args.depth} | {label} | {act} | {shown} | {r / ref_r:.2f}x | {share:.0%} |"
            )
        print(
            f"| {w}x{args.depth} | plain matmul [2, {BATCH}, {w}] x [2, {w}, {w}] | — | {rate / 1e9:.1f} GFLOP/s | — | 100% |"
        )
    if args.pixel_sizes:
        pixel_table(args)


if __name__ == "__main__":
    main()
