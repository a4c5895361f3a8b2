"""How many env-steps a second the vector env (vector_env.py) plays, against env.IntersectionEnv.

    python benchmarks/vector_speed.py                  # B = 1, 64, 256, 1,024, 4,096, one run each
    python benchmarks/vector_speed.py --batch 1 256    # some widths only

One process, one thread. Both sims play the 72 configurations (MAPS §4.2.1) with 3 learners and
seeded uniform random actions, each episode to its end: env.IntersectionEnv one episode after
another, the vector env with B rows in lockstep and gymnasium's next-step autoreset (a finished
row's next step is its reset, drawing a new configuration). Resets are timed in both, as a
training loop pays for them too. An env-step is one decision of one episode (15 simulation
sub-steps of its vehicles); a vector row's reset step is not an env-step. Reported per
width: env-steps, wall and CPU seconds, env-steps per CPU second, and that over highway-env's.
On a machine shared with other jobs the wall time is an upper bound; compare the CPU columns.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repo root

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import env as E  # noqa: E402
import scenarios as S  # noqa: E402
import vector_env as V  # noqa: E402

N_LEARNERS = 3   # the paper's main setting (§4.2.3)
SEED = 0
WIDTHS = (1, 64, 256, 1024, 4096)
ENV_STEPS = 40_000          # a width's budget: steps = ENV_STEPS // B lockstep steps, within
MIN_STEPS, MAX_STEPS = 20, 2000   # these bounds


def clocks():
    return time.perf_counter(), time.process_time()


def run_highway(configs, steps, rng):
    """env.IntersectionEnv for `steps` env-steps (resets included in the time)."""
    env = E.IntersectionEnv(configs, N_LEARNERS)
    env.reset(seed=SEED)
    wall, cpu = clocks()
    for _ in range(steps):
        *_, terminated, truncated, _ = env.step(rng.integers(0, 2, N_LEARNERS))
        if terminated or truncated:
            env.reset()
    end_wall, end_cpu = clocks()
    return steps, end_wall - wall, end_cpu - cpu


def run_vector(configs, width, steps, rng):
    """VectorIntersectionEnv with `width` rows for `steps` lockstep steps (next-step autoreset)."""
    venv = V.VectorIntersectionEnv(configs, N_LEARNERS, num_envs=width)
    venv.reset(seed=SEED)
    env_steps = 0
    wall, cpu = clocks()
    for _ in range(steps):
        *_, info = venv.step(rng.integers(0, 2, (width, N_LEARNERS)))
        env_steps += int((info["steps"] > 0).sum())     # the rows stepped, not reset
    end_wall, end_cpu = clocks()
    return env_steps, end_wall - wall, end_cpu - cpu


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, nargs="+", default=list(WIDTHS), help="widths B to time")
    args = parser.parse_args(argv)
    configs = S.configurations()
    rng = np.random.default_rng(SEED)
    print(f"Machine: {platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"numpy {np.__version__}; load average before {os.getloadavg()[0]:.2f}")
    rows = [("env.IntersectionEnv (highway-env)", *run_highway(configs, MAX_STEPS, rng))]
    for width in args.batch:
        steps = min(MAX_STEPS, max(MIN_STEPS, ENV_STEPS // width))
        rows.append((f"VectorIntersectionEnv, B = {width:,}", *run_vector(configs, width, steps, rng)))
    base = rows[0][1] / rows[0][3]
    print(f"72 configurations, {N_LEARNERS} learners, uniform random actions (seed {SEED}); "
          f"load average after {os.getloadavg()[0]:.2f}\n")
    print("| sim | env-steps | wall [s] | CPU [s] | env-steps / CPU s | us / env-step (CPU) | vs highway-env |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, env_steps, wall, cpu in rows:
        rate = env_steps / cpu
        print(f"| {name} | {env_steps:,} | {wall:.2f} | {cpu:.2f} | {rate:,.0f} | {1e6 / rate:.1f} | {rate / base:.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
