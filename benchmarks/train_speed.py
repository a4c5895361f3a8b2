"""How fast `python train.py` trains one episode at a time in N processes, and with episodes in lockstep.

    python benchmarks/train_speed.py                    # the recipe: --lockstep 1 with N = 1 and 2, --lockstep 32
    python benchmarks/train_speed.py --episodes 2000    # the same, 2,000 episodes (a couple of minutes)
    python benchmarks/train_speed.py --preset paper --runs 1x1 1x2 1x4

Trains the preset once per run LxN (--lockstep L, --processes N) in a temporary folder, one after
the other, and reports the wall seconds, episodes per second, the share of the wall time spent
playing episodes (collection: the vector env and the networks' forward passes, in N processes)
and in PPO updates (in the main process, with logging and checkpoints), and each run's speed-up
over the first. It also checks that runs with the same L wrote the same episodes.csv, as the
numbers must not depend on N, and says whether another L wrote the same one too.

On a machine shared with other jobs the wall time is an upper bound, and with Linux's autogroup
scheduling (/proc/sys/kernel/sched_autogroup_enabled) the other sessions' jobs get the same share
of the cores however many processes this run starts, so its N = 2 cannot show its speed-up. So
the script also counts CPU time: in all processes, and along the critical path, which is what
the wall time would be with N idle cores: the main process's CPU seconds (all of them: updates,
logs, checkpoints and handing out the episodes; with N = 1 also playing them), plus, with N > 1,
per batch the CPU seconds of the process that played the most of it (each episode's CPU time is
taken in the process that plays it). The load average is printed before and after.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repo root

import argparse  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import runfolder  # noqa: E402
import train  # noqa: E402


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def cpu_seconds():
    """User + system CPU seconds of this process and of its finished children (the player processes)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def train_timed(cfg):
    """train.train(cfg), with each episode's CPU time taken where it is played (the player
    processes are forked, so they inherit the timing); returns (summary, CPU seconds in all processes,
    critical-path CPU seconds)."""
    play, play_batch, slowest = train.Player.play_lockstep, runfolder.Run.play, []

    def timed_play(self, jobs):
        start = time.process_time()
        results = play(self, jobs)
        cpu = time.process_time() - start          # the lockstep's, counted on its first episode
        return [{**r, "cpu": cpu if n == 0 else 0.0, "pid": os.getpid()} for n, r in enumerate(results)]

    def timed_play_batch(self, *args):
        episodes = play_batch(self, *args)
        per_process = {}
        for e in episodes:
            per_process[e["pid"]] = per_process.get(e["pid"], 0.0) + e["cpu"]
        slowest.append(max(per_process.values()))
        return episodes
    train.Player.play_lockstep, runfolder.Run.play = timed_play, timed_play_batch
    try:
        main_start, total_start = time.process_time(), cpu_seconds()
        summary = train.train(cfg)
        main, total = time.process_time() - main_start, cpu_seconds() - total_start
    finally:
        train.Player.play_lockstep, runfolder.Run.play = play, play_batch
    return summary, total, main + (sum(slowest) if cfg.processes > 1 else 0.0)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--preset", choices=sorted(train.PRESETS), default=train.DEFAULT_PRESET)
    parser.add_argument("--episodes", type=int, help="episodes per cycle instead of the preset's")
    parser.add_argument("--runs", nargs="+", default=["1x1", "1x2", "32x1"],
                        help="the runs to compare, each LxN: --lockstep L, --processes N")
    args = parser.parse_args()
    try:
        runs = [tuple(int(v) for v in run.split("x")) for run in args.runs]
    except ValueError:
        parser.error("--runs: each run is LxN, e.g. 32x1")
    if any(n < 1 for run in runs for n in run) or (args.episodes is not None and args.episodes < 1):
        parser.error("--runs' L and N and --episodes must be >= 1")
    overrides = {"episodes_per_cycle": args.episodes} if args.episodes else {}
    print(f"machine: {platform.platform()}, {train.available_cores()} cores for this process, torch threads 1")
    episodes = f", {args.episodes} episodes per cycle" if args.episodes else ""
    print(f"preset {args.preset}{episodes}, seed {args.seed}; load average (1, 5, 15 min) before: {load()}")
    print("| lockstep | processes | episodes | wall [s] | episodes / s | playing episodes | PPO updates etc. | speed-up "
          "| CPU, all processes [s] | CPU, critical path [s] | speed-up on idle cores (critical path) "
          "| episodes.csv as the first run's |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    first, logs = None, {}
    for lockstep, n in runs:
        with tempfile.TemporaryDirectory() as out:
            cfg = train.Config(**{**train.PRESETS[args.preset], **overrides, "seed": args.seed, "out": out,
                                  "progress": False, "processes": n, "lockstep": lockstep})
            s, cpu, path = train_timed(cfg)
            with open(f"{out}/episodes.csv", "rb") as f:
                log = f.read()
        episodes, wall = s["train_episodes"] + s["phase1_episodes"], s["wall_seconds"]
        first = first or (wall, path, log)
        print(f"| {lockstep} | {n} | {episodes:,} | {wall:.1f} | {episodes / wall:.1f} | {s['sim_seconds'] / wall:.0%} "
              f"| {s['learn_seconds'] / wall:.0%} | {first[0] / wall:.2f}x | {cpu:.1f} | {path:.1f} "
              f"| {first[1] / path:.2f}x | {'same' if log == first[2] else 'differs'} |", flush=True)
        if logs.setdefault(lockstep, log) != log:
            print(f"error: --lockstep {lockstep} --processes {n} wrote another episodes.csv than with fewer processes")
            return 1
    print(f"runs with the same lockstep wrote the same episodes.csv; load average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
