"""Episodes a second of the imitation and the baselines, this checkout against another, and
whether the two give the same logs byte for byte.

    nice -n 10 python benchmarks/loop_speed.py --against ../other-checkout          # every run
    nice -n 10 python benchmarks/loop_speed.py --against DIR --only imitate-rule qmixwd

Each run is a command line of `python -m research.train --imitate` (DAgger, research/imitate.py)
or of a baseline (baselines/), its main() called in a child process from each checkout's root
with the same flags and seed, one thread, and timed in CPU seconds there (imports left out).
This checkout plays the imitation at two widths of --lockstep: 1, one episode at a time, and
20, a whole DAgger round; the baselines play one episode at a time. Each is played twice, for n
episodes and for 1, so that the set-up and the end of a run (the run folder, the networks,
curves.png) drop out too: episodes per CPU second is (n - 1) / (CPU seconds of n - CPU seconds
of 1), the DAgger fits and the baselines' gradient steps included. Reported per run: the n - 1
episodes, the wall seconds of the n-episode child and the CPU seconds of its main(), that rate,
the speed-up over the other checkout, and whether episodes.csv, updates.jsonl, pretrain.csv and
summary.json (less its timings) are byte-identical to the other checkout's. On a machine shared
with other jobs the wall time is an upper bound; compare the CPU columns.
"""
import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))     # this checkout's root
SEED = 42
IMITATE = ["research.train", "--preset", "smoke", "--imitate", "--seed", str(SEED), "--no-progress"]
QMIXWD = ["baselines.qmixwd", "--demo-episodes", "10", "--seed", str(SEED), "--no-progress"]
VN_MADDPG = ["baselines.vn_maddpg", "--seed", str(SEED), "--no-progress"]
RUNS = {   # name: (flags for n episodes, n, widths of --lockstep for this checkout; None: the flags as they are)
    "imitate-rule": (lambda n: IMITATE + ["--teacher", "rule", "--imitate-episodes", str(n)], 61, (1, 20)),
    "imitate-planner": (lambda n: IMITATE + ["--teacher", "planner", "--imitate-episodes", str(n)], 23, (1, 20)),
    "qmixwd": (lambda n: QMIXWD + ["--episodes", str(n)], 201, (None,)),     # n RL episodes after 10 demonstrations
    "vn-maddpg": (lambda n: VN_MADDPG + ["--episodes", str(n)], 101, (None,)),
}
LOGS = ("episodes.csv", "updates.jsonl", "pretrain.csv", "summary.json")
TIMINGS = ("wall_seconds", "sim_seconds", "learn_seconds")     # summary.json's keys that are clocks


DRIVER = ("import importlib, sys, time; main = importlib.import_module(sys.argv[1]).main; "
          "start = time.process_time(); main(sys.argv[2:]); print(time.process_time() - start)")


def child(root, argv):
    """Run `python -m argv` in `root`, one thread, no bytecode written there: (wall seconds of the
    child, CPU seconds of its main(), imports left out)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    wall = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", DRIVER, *argv], cwd=root, env=env, check=True, capture_output=True,
                          text=True)
    return time.perf_counter() - wall, float(done.stdout.split()[-1])


def logs(out):
    """The run folder's logs as bytes (summary.json without its timings); None for a missing file."""
    found = {}
    for name in LOGS:
        path = os.path.join(out, name)
        if not os.path.exists(path):
            found[name] = None
        elif name == "summary.json":
            with open(path) as f:
                found[name] = json.dumps({k: v for k, v in json.load(f).items() if k not in TIMINGS}).encode()
        else:
            with open(path, "rb") as f:
                found[name] = f.read()
    return found


def main(argv=None):
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--against", required=True, metavar="DIR", help="the other checkout's root")
    parser.add_argument("--only", nargs="+", choices=list(RUNS), default=list(RUNS), help="runs to time")
    args = parser.parse_args(argv)
    print(f"Machine: {platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}; "
          f"load average before {os.getloadavg()[0]:.2f}")
    print(f"{'run':<17} {'checkout':<24} {'episodes':>8} {'wall s':>8} {'CPU s':>8} {'ep/CPU s':>9} {'speed-up':>9}  "
          "logs")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.only:
            flags, episodes, widths = RUNS[name]
            plays = [("other", args.against, [])] + [
                (f"this, --lockstep {w}" if w else "this", HERE, ["--lockstep", str(w)] if w else []) for w in widths]
            reference, base = None, None
            for label, root, extra in plays:
                out = os.path.join(tmp, f"{name}-{len(os.listdir(tmp))}")
                _, short = child(root, flags(1) + extra + ["--out", out + "-1"])   # start-up, set-up and the end
                wall, cpu = child(root, flags(episodes) + extra + ["--out", out])
                rate = (episodes - 1) / max(cpu - short, 1e-9)
                found = logs(out)
                if reference is None:
                    reference, base, same = found, rate, "(reference)"
                else:
                    differing = [n for n in LOGS if found[n] != reference[n]]
                    same = "byte-identical" if not differing else "differ: " + ", ".join(differing)
                print(f"{name:<17} {label:<24} {episodes - 1:>8} {wall:>8.1f} {cpu:>8.1f} {rate:>9.2f} "
                      f"{rate / base:>8.2f}x  {same}", flush=True)


if __name__ == "__main__":
    main()
