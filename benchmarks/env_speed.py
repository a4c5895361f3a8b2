"""How fast env.py steps, and proof that its shortcut changes nothing (env.py, RouteVehicle).

    python benchmarks/env_speed.py               # 5 repeats, prints a markdown table for docs/speed.md
    python benchmarks/env_speed.py --repeats 1   # quicker

Times env.step over all 72 configurations (MAPS §4.2), 3 learners, one fixed random action
sequence per configuration (np.random.default_rng(0)), each episode to its end:
  (a) IntersectionEnv as used for training: vehicles take their route lane as their current lane;
  (b) the same vehicles with highway-env's stock stepping (route_lanes_only=False: the closest of
      all 36 lanes is searched after every 1/15 s sub-step).
(a) and (b) must give bit-identical trajectories (every vehicle's position after every step) and
outcomes; the script stops with an AssertionError otherwise.
  (c) for reference only: stock gymnasium.make("intersection-multi-agent-v0") with 3 controlled
      vehicles stepping random actions, 24 seeded episodes. Its configuration differs (IDM traffic
      spawned every step, Kinematics observations of 15 vehicles, target speeds 0/4.5/9 m/s,
      13 s episodes), so it is a speed reference, not a like-for-like comparison.
All three step at 1 Hz with a 15 Hz simulation. Reported: the median over repeats of ms per step.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repo root

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

import env as E  # noqa: E402
import scenarios as S  # noqa: E402
from tools.rule import outcome  # noqa: E402

N_LEARNERS = 3   # the paper's main setting (§4.2.3)
SEED = 0         # of the random action sequences


def run_ours(route_lanes_only, configs, actions):
    """All configurations to the end of their episodes.

    Returns (seconds spent inside env.step, steps, trajectories, outcomes): a trajectory is one
    (n_vehicles, 2) array of positions [m] per step."""
    env = E.IntersectionEnv(configs, N_LEARNERS, route_lanes_only=route_lanes_only)
    seconds, steps, trajectories, outcomes = 0.0, 0, [], []
    for scenario, episode_actions in zip(configs, actions):   # episode_actions: (MAX_STEPS, k)
        env.reset(options={"scenario": scenario})
        trajectory, done, t = [], False, 0
        while not done:
            start = time.perf_counter()
            _, _, terminated, truncated, info = env.step(episode_actions[t])
            seconds += time.perf_counter() - start
            t, steps, done = t + 1, steps + 1, terminated or truncated
            trajectory.append(np.array([car.body.position for car in env.cars]))
        trajectories.append(trajectory)
        outcomes.append(outcome(info))
    return seconds, steps, trajectories, outcomes


def run_stock(episodes):
    """Stock intersection-multi-agent-v0, 3 controlled vehicles, seeded random actions."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the env ids)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # "intersection-multi-agent-v0 is out of date"
        env = gym.make("intersection-multi-agent-v0", config={"controlled_vehicles": N_LEARNERS})
    env.action_space.seed(SEED)
    seconds, steps = 0.0, 0
    for episode in range(episodes):
        env.reset(seed=episode)
        done = False
        while not done:
            action = env.action_space.sample()
            start = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            seconds += time.perf_counter() - start
            steps, done = steps + 1, terminated or truncated
    env.close()
    return seconds, steps


def assert_identical(a, b):
    """(a) and (b): same outcome and bit-identical positions after every step, per configuration."""
    (_, steps_a, traj_a, out_a), (_, steps_b, traj_b, out_b) = a, b
    assert steps_a == steps_b, f"step counts differ: {steps_a} vs {steps_b}"
    assert out_a == out_b, "outcomes differ"
    for n, (ta, tb) in enumerate(zip(traj_a, traj_b)):
        assert len(ta) == len(tb) and all(np.array_equal(pa, pb) for pa, pb in zip(ta, tb)), \
            f"trajectories differ in configuration {n}"


def _version(package):
    from importlib.metadata import version
    return version(package)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats of each variant")
    parser.add_argument("--stock-episodes", type=int, default=24,
                        help="episodes of (c) per repeat (~10 steps of ~50 ms each)")
    args = parser.parse_args(argv)

    configs = S.configurations()
    actions = np.random.default_rng(SEED).integers(0, 2, (len(configs), E.MAX_STEPS, N_LEARNERS))
    ms = {"a": [], "b": [], "c": []}
    for repeat in range(args.repeats):
        a = run_ours(True, configs, actions)
        b = run_ours(False, configs, actions)
        assert_identical(a, b)
        c = run_stock(args.stock_episodes)
        for key, (seconds, steps, *_) in zip("abc", (a, b, c)):
            ms[key].append(1000 * seconds / steps)
        print(f"repeat {repeat + 1}/{args.repeats}: " + ", ".join(
            f"({k}) {v[-1]:.3f} ms" for k, v in ms.items()), file=sys.stderr)
    median = {k: statistics.median(v) for k, v in ms.items()}
    outcomes = {o: a[3].count(o) for o in ("success", "collision", "timeout")}

    print(f"Machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"highway-env {_version('highway-env')}, numpy {np.__version__}")
    print(f"72 configurations x 1 random action sequence, {N_LEARNERS} learners: {a[1]} steps per "
          f"run ({', '.join(f'{n} {o}' for o, n in outcomes.items())}); (a) and (b) trajectories "
          f"and outcomes identical. (c): {c[1]} steps of {args.stock_episodes} episodes. "
          f"Median of {args.repeats} repeats.\n")
    print("| env.step (1 Hz decision, 15 Hz simulation) | ms / step | time / time of (a) |")
    print("|---|---:|---:|")
    print(f"| (a) `IntersectionEnv`, route lanes only (ours) | {median['a']:.2f} | 1.0 |")
    print(f"| (b) `IntersectionEnv`, `route_lanes_only=False` (stock closest-lane search) | "
          f"{median['b']:.2f} | {median['b'] / median['a']:.1f} |")
    print(f"| (c) stock `intersection-multi-agent-v0`, 3 controlled vehicles (other traffic and "
          f"observations: reference only) | {median['c']:.2f} | {median['c'] / median['a']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
