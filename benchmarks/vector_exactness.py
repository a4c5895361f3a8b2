"""Is the vector env (vector_env.py) bit-identical to env.IntersectionEnv (highway-env)? 11,448 episodes.

    python benchmarks/vector_exactness.py              # every episode below; ~15-30 CPU minutes
    python benchmarks/vector_exactness.py --limit 20   # the first 20 scenarios of each source: a quick look

Episodes: every scenario of the 72 configurations (MAPS §4.2.1), splits/train.json (1,000) and
splits/test.json (200), for k = 1, 3 and 5 learners, each under three random action mixes,
one seeded sequence per episode: uniform (P(accelerate) = 0.5), mostly accelerating (0.8) and
mostly decelerating (0.2; nearly stopped cars, where highway-env's steering is at its most
sensitive). 1,272 x 3 x 3 = 11,448 episodes. Both sims play each episode side by side
(vector_env.lockstep, rows of up to 256 in lockstep): after the reset and after every step every
vehicle's position, heading, speed, target speed, lane, crashed flag and pending impact, the
rewards, terminated/truncated, both observations and the info must be equal bit for bit, and so
must the outcomes. Prints the counts per k and mix and the CPU seconds; exits 1 on any difference.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repo root

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from fractions import Fraction  # noqa: E402

import numpy as np  # noqa: E402

import env as E  # noqa: E402
import scenarios as S  # noqa: E402
import vector_env as V  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SOURCES = {"72": S.configurations, "train": lambda: S.load_scenarios(os.path.join(ROOT, "splits", "train.json")),
           "test": lambda: S.load_scenarios(os.path.join(ROOT, "splits", "test.json"))}
MIXES = {"uniform": 0.5, "mostly-accelerate": 0.8, "mostly-decelerate": 0.2}   # P(accelerate)
LEARNERS = (1, 3, 5)
CHUNK = 256      # rows in lockstep (and highway-env envs alive) at a time
SEED = 0


def ddot_rounding(pairs=2000, seed=0):
    """How this machine's np.dot rounds a0 b0 + a1 b1 (BLAS's ddot, which highway-env calls for
    2-vectors): "two roundings" (each product, then the sum), "fused" (a0 b0 rounded, then a1 b1
    added to it with one rounding: an FMA), or "neither", by exact rational arithmetic on random
    pairs."""
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-50, 50, (pairs, 2)), rng.uniform(-1, 1, (pairs, 2))
    dots = [float(np.dot(x, y)) for x, y in zip(a, b)]
    two = [float(x[0] * y[0] + x[1] * y[1]) for x, y in zip(a, b)]
    fused = [float(Fraction(float(x[0] * y[0])) + Fraction(x[1]) * Fraction(y[1])) for x, y in zip(a, b)]
    return "two roundings" if dots == two else "fused" if dots == fused else "neither"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--limit", type=int, default=None, help="only the first LIMIT scenarios of each source")
    args = parser.parse_args(argv)
    scenarios = [s for load in SOURCES.values() for s in load()[:args.limit]]
    start_cpu, start_wall = time.process_time(), time.perf_counter()
    print(f"Machine: {platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"numpy {np.__version__}, np.dot of 2-vectors: {ddot_rounding()}; load average {os.getloadavg()[0]:.2f}")
    print(f"{len(scenarios)} scenarios ({', '.join(SOURCES)}), k = {LEARNERS}, mixes {list(MIXES)}, seed {SEED}\n")
    print("| k | actions | episodes | steps | steps differing | outcomes differing | success | collision | timeout |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    total = {"episodes": 0, "steps": 0, "steps_differing": 0, "outcomes_differing": 0}
    first = None
    rng = np.random.default_rng(SEED)
    for k in LEARNERS:
        playable = [s for s in scenarios if len(s.vehicles) >= k]
        for mix, p_accelerate in MIXES.items():
            row = {"episodes": 0, "steps": 0, "steps_differing": 0, "outcomes_differing": 0,
                   "outcomes": {"success": 0, "collision": 0, "timeout": 0}}
            for n in range(0, len(playable), CHUNK):
                chunk = playable[n:n + CHUNK]
                actions = (rng.random((len(chunk), E.MAX_STEPS, k)) < p_accelerate).astype(int)
                report = V.lockstep(chunk, k, actions)
                for key in total:
                    row[key] += report[key]
                for outcome, count in report["outcomes"].items():
                    row["outcomes"][outcome] += count
                first = first or report["first"]
            print(f"| {k} | {mix} | {row['episodes']:,} | {row['steps']:,} | {row['steps_differing']} | "
                  f"{row['outcomes_differing']} | {row['outcomes']['success']:,} | {row['outcomes']['collision']:,} | "
                  f"{row['outcomes']['timeout']:,} |", flush=True)
            for key in total:
                total[key] += row[key]
    print(f"\nall: {total['episodes']:,} episodes, {total['steps']:,} steps; {total['steps_differing']} steps and "
          f"{total['outcomes_differing']} outcomes differ. CPU {time.process_time() - start_cpu:.0f} s, wall "
          f"{time.perf_counter() - start_wall:.0f} s; load average {os.getloadavg()[0]:.2f}")
    if first:
        print(f"first difference: {first}")
    return 1 if total["steps_differing"] or total["outcomes_differing"] else 0


if __name__ == "__main__":
    sys.exit(main())
