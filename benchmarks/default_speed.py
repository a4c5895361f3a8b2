"""How fast the default trains beside the recipe it grew from: training episodes per second.

    python benchmarks/default_speed.py                     # 10,240 episodes of each, seed 42
    python benchmarks/default_speed.py --episodes 2560

Trains, one after the other in this process, each for the same number of episodes (40 batches of
256 at the default): the studies' recipe (`--preset recipe`: minibatch 2048, each batch played
after the previous update), the default on one core (`--preset default --cores 1`: minibatch
1,024, each batch played ahead, here) and the default as `python train.py` runs it (`--cores 2`:
the batch played ahead plays in a second process while this one learns). Reports per run the
wall seconds of training (start-up and imports excluded), episodes per wall second, the CPU
seconds of both processes, where the wall time went (waiting for the batch being played, and
the rest: PPO updates, logging, checkpoints) and the speed-up over the recipe; and whether
`--cores 2` wrote the episodes.csv of `--cores 1` (it must: the same numbers). On a machine
shared with other jobs the wall times are upper bounds; the load average is printed before and
after.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repo root

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402

import train  # noqa: E402

RUNS = [("the recipe (`--preset recipe`)", "recipe", {}),
        ("the default on one core (`--preset default --cores 1`)", "default", {"cores": 1}),
        ("the default (`python train.py`: `--cores 2`)", "default", {})]


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--episodes", type=int, default=10240, help="training episodes of each run")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    print(f"machine: {platform.platform()}, {os.cpu_count()} CPUs, torch threads 1 per process")
    print(f"{args.episodes:,} episodes each, seed {args.seed}; load average (1, 5, 15 min) before: {load()}")
    print("| run | wall [s] | episodes / s | CPU [s], both processes | waiting for the batch | the rest (PPO etc.) "
          "| speed-up over the recipe |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    first, logs = None, {}
    for name, preset, overrides in RUNS:
        with tempfile.TemporaryDirectory() as out:
            cfg = train.Config(**{**train.PRESETS[preset], **overrides, "episodes_per_cycle": args.episodes,
                                  "seed": args.seed, "out": out, "progress": False})
            s = train.train(cfg)
            with open(f"{out}/episodes.csv", "rb") as f:
                logs[name] = f.read()
        wall = s["wall_seconds"]
        first = first or wall
        print(f"| {name} | {wall:.1f} | {args.episodes / wall:.0f} | {s['cpu_seconds']:.1f} "
              f"| {s['sim_seconds'] / wall:.0%} | {s['learn_seconds'] / wall:.0%} | {first / wall:.2f}x |", flush=True)
    one, two = (logs[name] for name, _, _ in RUNS[1:])
    print(f"--cores 2 wrote the episodes.csv of --cores 1: {'yes' if one == two else 'NO'}")
    print(f"load average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
