"""How fast `python train.py` trains with --workers 1 and with more, side by side (issue 13).

    python benchmarks/train_speed.py                    # `python train.py`'s default (the recipe), N = 1 and 2
    python benchmarks/train_speed.py --episodes 2000    # the same, 2,000 episodes (a couple of minutes)
    python benchmarks/train_speed.py --preset paper --workers 1 2 4

Trains the preset once per N in a temporary folder, one after the other, and reports the wall
seconds, episodes per second, the share of the wall time spent playing episodes (collection:
env.step and the networks' forward passes, in N processes) and in PPO updates (in the main
process; with logging and checkpoints), each N's speed-up over the first, and the CPU seconds
the run used in all its processes (on a machine shared with other jobs the wall time is an upper
bound, and the CPU time says what parallelism cost). It also checks that every N wrote the same
episodes.csv, as the numbers must not depend on N. The load average is printed before and after.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repo root

import argparse  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402

import train  # noqa: E402


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def cpu_seconds():
    """User + system CPU seconds of this process and of its finished children (the workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--preset", choices=sorted(train.PRESETS), default=train.DEFAULT_PRESET)
    parser.add_argument("--episodes", type=int, help="episodes per cycle instead of the preset's")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="the N to compare")
    args = parser.parse_args()
    if any(n < 1 for n in args.workers) or (args.episodes is not None and args.episodes < 1):
        parser.error("--workers and --episodes must be >= 1")
    overrides = {"episodes_per_cycle": args.episodes} if args.episodes else {}
    print(f"machine: {platform.platform()}, {train.available_cores()} cores for this process, torch threads 1")
    episodes = f", {args.episodes} episodes per cycle" if args.episodes else ""
    print(f"preset {args.preset}{episodes}, seed {args.seed}; load average (1, 5, 15 min) before: {load()}")
    print("| workers | episodes | wall [s] | episodes / s | playing episodes | PPO updates | speed-up | CPU [s] |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    first_rate, first_log = None, None
    for n in args.workers:
        with tempfile.TemporaryDirectory() as out:
            cfg = train.Config(**{**train.PRESETS[args.preset], **overrides, "seed": args.seed, "out": out,
                                  "progress": False, "workers": n})
            cpu = cpu_seconds()
            s = train.train(cfg)
            cpu = cpu_seconds() - cpu
            with open(f"{out}/episodes.csv", "rb") as f:
                log = f.read()
        episodes, wall = s["train_episodes"] + s["phase1_episodes"], s["wall_seconds"]
        rate = episodes / wall
        first_rate, first_log = first_rate or rate, first_log or log
        print(f"| {n} | {episodes:,} | {wall:.1f} | {rate:.1f} | {s['sim_seconds'] / wall:.0%} "
              f"| {s['learn_seconds'] / wall:.0%} | {rate / first_rate:.2f}x | {cpu:.1f} |", flush=True)
        if log != first_log:
            print(f"error: --workers {n} wrote another episodes.csv than --workers {args.workers[0]}")
            return 1
    print(f"every N wrote the same episodes.csv; load average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
