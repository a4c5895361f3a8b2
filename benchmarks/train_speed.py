"""How fast `python train.py` trains with a batch's episodes played L at a time in lockstep (--lockstep L).

    python benchmarks/train_speed.py                    # the recipe: --lockstep 1, 8 and 32
    python benchmarks/train_speed.py --episodes 640     # the same, 640 episodes
    python benchmarks/train_speed.py --preset paper --lockstep 1 2

Trains the preset once per width L in a temporary folder, one after the other, in this one
process, and reports the wall seconds, episodes per second, the share of the wall time spent
playing episodes (the vector env and the networks' forward passes, batched over the L episodes
in lockstep) and in PPO updates (with logging and checkpoints), each run's speed-up over the
first, its CPU seconds (user + system) and whether it wrote the first run's episodes.csv. A
width above the preset's --episodes-per-update plays each batch at once, as that width does
(the recipe's batch is 32). On a machine shared with other jobs the wall time is an upper bound
and the CPU seconds are the steadier figure; the load average is printed before and after.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repo root

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import train  # noqa: E402


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--preset", choices=sorted(train.PRESETS), default=train.DEFAULT_PRESET)
    parser.add_argument("--episodes", type=int, help="episodes per cycle instead of the preset's")
    parser.add_argument("--lockstep", type=int, nargs="+", default=[1, 8, 32], help="the widths L to compare")
    args = parser.parse_args()
    if min(args.lockstep) < 1 or (args.episodes is not None and args.episodes < 1):
        parser.error("--lockstep's widths and --episodes must be >= 1")
    overrides = {"episodes_per_cycle": args.episodes} if args.episodes else {}
    print(f"machine: {platform.platform()}, one process, torch threads 1")
    episodes = f", {args.episodes} episodes per cycle" if args.episodes else ""
    print(f"preset {args.preset}{episodes}, seed {args.seed}; load average (1, 5, 15 min) before: {load()}")
    print("| lockstep | episodes | wall [s] | episodes / s | playing episodes | PPO updates etc. | speed-up "
          "| CPU [s] | speed-up in CPU | episodes.csv as the first run's |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    first = None
    for lockstep in args.lockstep:
        with tempfile.TemporaryDirectory() as out:
            cfg = train.Config(**{**train.PRESETS[args.preset], **overrides, "seed": args.seed, "out": out,
                                  "progress": False, "lockstep": lockstep})
            cpu = time.process_time()
            s = train.train(cfg)
            cpu = time.process_time() - cpu
            with open(f"{out}/episodes.csv", "rb") as f:
                log = f.read()
        episodes, wall = s["train_episodes"] + s["phase1_episodes"], s["wall_seconds"]
        first = first or (wall, cpu, log)
        print(f"| {lockstep} | {episodes:,} | {wall:.1f} | {episodes / wall:.1f} | {s['sim_seconds'] / wall:.0%} "
              f"| {s['learn_seconds'] / wall:.0%} | {first[0] / wall:.2f}x | {cpu:.1f} | {first[1] / cpu:.2f}x "
              f"| {'same' if log == first[2] else 'differs'} |", flush=True)
    print(f"load average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
