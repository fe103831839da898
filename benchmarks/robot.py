"""The robot runtime's timing on the simulated robot (virtual clock; issue 10's measurements).

1. Asynchronous deployment of the robot's default Fetch diffusion base (the shipped long-chunk
   one, H = 8), 200 ms waypoints, 50 episodes per row: idle gaps between chunks, the largest
   command-time gap and the aggregation's ESS at 300 / 500 / 800 ms model latency, with one
   query in flight and with two.
2. Reset-time learning: SAC update time per reset and the wait it adds to a 15 s reset, with the
   CPU learner (256 x 3, the Fetch preset's 2 gradient steps per block) and with the paper's
   budget (3 x 2048 networks, 5 gradient steps per block = DSRL's 20 per vector step of 4 envs).
   The paper measured 76 ms per reset on its hardware.

    python benchmarks/robot.py [--episodes 50] [--paper-episodes 4] [--out docs/robot_bench.md]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def deployment_rows(episodes: int) -> list[str]:
    from pss.generators import load_generator
    from pss.generators.zoo import robot_base
    from pss.robot.clock import VirtualClock
    from pss.robot.deploy import DeployConfig, prior_noise, run_deployment
    from pss.robot.policy import TimedPolicy
    from pss.robot.sim_robot import LatencyModel, SimOperator, SimRobot, SimRobotConfig

    gen = load_generator(robot_base("fetch-pick-place", "diffusion"))
    rows = []
    for latency in (0.3, 0.5, 0.8):
        for in_flight in (1, 2):
            clock = VirtualClock()
            robot = SimRobot("fetch-pick-place", gen.normalization, clock, SimRobotConfig(seed=1))
            op = SimOperator(clock, reset_s=10.0, seed=1)
            policy = TimedPolicy(gen, clock, LatencyModel(latency, 0.05), timeout_s=10.0, seed=1)
            t0 = time.time()
            with tempfile.TemporaryDirectory() as d:
                s = run_deployment(
                    robot,
                    op,
                    clock,
                    policy,
                    prior_noise(gen.noise_dim, 1),
                    DeployConfig(episodes, in_flight),
                    Path(d) / "log.jsonl",
                ).summary()
            if s["commands"]:
                gap = f"{s['largest_gap_steps']} ({0.2 * s['largest_gap_steps']:.1f} s)"
                late = f"{s['passed_points'] / s['commands']:.2f}"
            else:  # every point of every chunk had passed: the robot never moved
                gap = (
                    f"whole episode ({s['episodes_without_motion']} of {s['episodes']} never moved)"
                )
                late = f"all {s['passed_points']:,}"
            rows.append(
                f"| {1e3 * latency:.0f} ± 50 ms | {in_flight} | {s['episodes']} | {s['commands']:,} | {s['idle_gaps']} | "
                f"{gap} | {late} | {s['mean_ess']:.2f} | {s['success_rate']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}] | "
                f"{time.time() - t0:.0f} s |"
            )
    return rows


def learning_rows(episodes: int, paper_episodes: int) -> list[str]:
    from pss.robot.commands import RobotTrainArgs, build_training_session
    from pss.robot.timing import timing_profile

    rows = []
    for label, hidden, per_block, n in (
        ("CPU learner: 256 x 3, 2 per block (Fetch preset)", (256, 256, 256), 2.0, episodes),
        (
            "paper budget: 3 x 2048, 5 per block (DSRL utd 20 / 4 envs)",
            (2048, 2048, 2048),
            5.0,
            paper_episodes,
        ),
    ):
        with tempfile.TemporaryDirectory() as d:
            s = build_training_session(
                RobotTrainArgs(
                    sim="fetch-pick-place",
                    family="diffusion",  # the base the table names (the robot default is flow)
                    virtual_clock=True,
                    episodes=n,
                    hidden=hidden,
                    gradient_steps_per_block=per_block,
                    warmup_blocks=0,
                    reset_s=15.0,
                    reset_jitter_s=3.0,
                    run_dir=Path(d) / "s",
                    max_update_s=600.0,
                    barrier_timeout_s=3600.0,
                )
            )
            s.run()
            s.learner.close()
            p = timing_profile(Path(d) / "s")
        # what the updates really took (the virtual clock charges a cost model instead), and the
        # wait they would cost past each reset; the first reset owes nothing
        u = np.asarray(p["measured_update_s_per_reset"][1:], float)
        n_up = np.asarray(p["updates_per_reset"][1:], float)
        waits = np.maximum(0.0, u - np.asarray(p["reset_s"][1 : 1 + len(u)], float))
        rows.append(
            f"| {label} | {len(u)} | {n_up.mean():.0f} | {1e3 * u.mean():.0f} ms | {1e3 * u.max():.0f} ms | "
            f"{np.mean(p['reset_s']):.1f} s | {int((waits > 0).sum())} | {waits.sum():.1f} s |"
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--learn-episodes", type=int, default=20)
    ap.add_argument("--paper-episodes", type=int, default=4)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    lines = [
        "Asynchronous deployment on the simulated Fetch robot (virtual clock, 200 ms waypoints, the shipped diffusion base with chunks of H = 8 (fetch-pick-place_diffusion_h8.pt) and prior noise, `python benchmarks/robot.py`):",
        "",
        "| model latency | queries in flight | episodes | commands | idle gaps between commands | largest gap (steps) | late points dropped per command | mean ESS | success [95% CI] | real time |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *deployment_rows(args.episodes),
        "",
        "Reset-time learning (virtual clock; the update runs for real on this CPU, one thread; a 15 ± 3 s reset):",
        "",
        "| learner | resets | gradient steps per reset | SAC update time per reset (mean) | max | reset (mean) | resets that waited | added wait in all |",
        "|---|---|---|---|---|---|---|---|",
        *learning_rows(args.learn_episodes, args.paper_episodes),
        "",
        "The paper measured 76 ms of SAC updates per reset on its hardware.",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
        print(json.dumps({"written": args.out}))


if __name__ == "__main__":
    main()
