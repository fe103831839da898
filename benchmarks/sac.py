"""SAC update throughput: PSS's SAC against Stable-Baselines3's SAC at identical settings.

Both: observation 28, action 8 (a PSS z for k = 8), batch 256, 256 x 3 ReLU networks, twin
critics, automatic temperature, the same replay contents; measured in the same run. PSS's
default trunk (LayerNorm + Tanh, DSRL's) is timed as an extra row.

    python benchmarks/sac.py [--updates 300] [--threads 1] [--device cpu]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def bench_ours(updates: int, device: str, hidden, activation: str, layernorm: bool, data) -> float:
    from pss.rl import SAC, ReplayBuffer, SACConfig

    sac = SAC(
        28,
        8,
        1.0,
        SACConfig(
            hidden=hidden,
            activation=activation,
            layernorm=layernorm,
            batch_size=256,
            target_entropy=None,
        ),
        device=device,
    )
    rb = ReplayBuffer(len(data[0]), 28, 8, device)
    rb.add(*data)
    sac.update(rb.sample(5, 256, sac.rng))  # warm-up
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t = time.perf_counter()
    done = 0
    while done < updates:
        n = min(50, updates - done)
        sac.update(rb.sample(n, 256, sac.rng))
        done += n
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return updates / (time.perf_counter() - t)


def bench_sb3(updates: int, device: str, hidden, data) -> float:
    import gymnasium as gym
    from stable_baselines3 import SAC as SB3SAC

    class Dummy(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (28,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (8,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(28, np.float32), {}

        def step(self, a):
            return np.zeros(28, np.float32), 0.0, False, False, {}

    model = SB3SAC(
        "MlpPolicy",
        Dummy(),
        batch_size=256,
        buffer_size=len(data[0]),
        learning_starts=0,
        policy_kwargs={"net_arch": list(hidden)},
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
    model.train(gradient_steps=5, batch_size=256)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t = time.perf_counter()
    model.train(gradient_steps=updates, batch_size=256)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return updates / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--updates", type=int, default=300)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--hidden", type=int, nargs="+", default=[256, 256, 256])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    n = 20_000
    data = (
        rng.normal(size=(n, 28)).astype(np.float32),
        rng.uniform(-1, 1, (n, 8)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, 28)).astype(np.float32),
        (rng.random(n) < 0.02).astype(np.float32),
    )
    hidden = tuple(args.hidden)
    sb3 = bench_sb3(args.updates, args.device, hidden, data)
    ours = bench_ours(args.updates, args.device, hidden, "ReLU", False, data)
    ours_ln = bench_ours(args.updates, args.device, hidden, "Tanh", True, data)
    print(
        f"device {args.device}, torch {torch.__version__}, {args.threads} thread(s), batch 256, "
        f"{'x'.join(map(str, hidden))} networks, twin critics, {args.updates} updates"
    )
    print("| implementation | network | updates/s | ratio vs SB3 |")
    print("|---|---|---|---|")
    print(f"| Stable-Baselines3 SAC | ReLU | {sb3:.1f} | 1.00x |")
    print(f"| PSS SAC (stacked critics, fused Adam) | ReLU | {ours:.1f} | {ours / sb3:.2f}x |")
    print(
        f"| PSS SAC (stacked critics, fused Adam) | LayerNorm + Tanh (default) | {ours_ln:.1f} | {ours_ln / sb3:.2f}x |"
    )


if __name__ == "__main__":
    main()
