"""How many configurations a second the privileged planner (tools/planner.py) plays: an older version of
the code against this one, side by side in one run.

    python benchmarks/planner_speed.py                                  # the 72, 3 learners
    python benchmarks/planner_speed.py --scenarios splits/test.json --limit 50 --learners 5
    python benchmarks/planner_speed.py --old 4ae2bec                    # the version to compare with

One episode per configuration, each played to its end with the planner choosing every action:
  old       planner.planner_policy of the --old revision's root modules and tools/ (extracted
            with git archive into a temporary folder), in env.IntersectionEnv, one episode after
            another;
  highway   this tree's planner.planner_policy, the same way;
  vector    this tree's planner.vector_policy, every configuration a row of one vector env
            (vector_env.play): the rows' searches batched at every decision.
The two highway-env columns run in child processes (one each), the vector one in this process.
Reported per column: configurations, wall and CPU seconds, configurations per CPU second, and
whether each configuration's outcome (success, steps, every learner's travel time) equals the old
planner's. On a machine shared with other jobs the wall time is an upper bound; compare CPU.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

OLD = "4ae2bec"      # the code before the planner drove its plans in vector_env batches


def outcome(info, b=None):
    pick = (lambda v: v) if b is None else (lambda v: v[b])
    return [bool(pick(info["success"])), int(pick(info["steps"])), [int(t) for t in pick(info["travel_time"])]]


def load(path, limit):
    """The configurations: the 72 (no path) or a scenario file's, the first `limit`."""
    import scenarios as S
    found = S.configurations() if path is None else S.load_scenarios(path)
    return found[:limit] if limit else found


def measure_highway(path, limit, learners):
    """One planner episode per configuration in env.IntersectionEnv, with the planner importable
    from sys.path (the tree under test). Prints a JSON line: wall, cpu, outcomes."""
    import env as E
    planner = import_planner()
    configs = load(path, limit)
    env = E.IntersectionEnv(configs, learners)
    wall, cpu = time.perf_counter(), time.process_time()
    outcomes = []
    for scenario in configs:
        obs, info = env.reset(options={"scenario": scenario})
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(planner.planner_policy(obs, env))
            done = terminated or truncated
        outcomes.append(outcome(info))
    print(json.dumps({"wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu, "outcomes": outcomes}))


def import_planner():
    """The planner of the tree first on sys.path: tools/planner.py, or the root planner.py of a
    revision from before tools/."""
    try:
        from tools import planner
    except ImportError:
        import planner
    return planner


def child(tree, args):
    """measure_highway in a child process whose modules come from `tree` first."""
    command = [sys.executable, os.path.abspath(__file__), "--measure", tree, "--learners", str(args.learners),
               "--limit", str(args.limit)] + (["--scenarios", os.path.abspath(args.scenarios)] if args.scenarios else [])
    done = subprocess.run(command, capture_output=True, text=True, cwd=tree)
    if done.returncode:
        sys.exit(f"error: the planner of {tree} failed:\n{done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def extract(revision, folder):
    """The root modules (*.py) of `revision`, and its tools/ package if it has one, written into `folder`."""
    names = subprocess.run(["git", "-C", ROOT, "ls-tree", "--name-only", revision], capture_output=True, text=True,
                           check=True).stdout.split()
    archive = subprocess.run(["git", "-C", ROOT, "archive", revision] + [n for n in names if n.endswith(".py")
                                                                          or n == "tools"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", metavar="FILE", help="configurations of FILE instead of the 72")
    parser.add_argument("--limit", type=int, default=0, help="the first N configurations only (0: all)")
    parser.add_argument("--learners", type=int, default=3, help="k (default 3)")
    parser.add_argument("--old", default=OLD, help=f"the revision to compare with (default {OLD})")
    parser.add_argument("--measure", metavar="TREE", help=argparse.SUPPRESS)     # the child's job
    args = parser.parse_args()
    if args.measure:
        sys.path.insert(0, args.measure)
        measure_highway(args.scenarios, args.limit, args.learners)
        return
    sys.path.insert(0, ROOT)
    import numpy as np
    import torch
    import vector_env as VE
    from tools import planner
    torch.set_num_threads(1)
    configs = load(args.scenarios, args.limit)
    with tempfile.TemporaryDirectory() as folder:
        extract(args.old, folder)
        runs = {f"old ({args.old})": child(folder, args)}
    runs["highway (this tree)"] = child(ROOT, args)
    wall, cpu = time.perf_counter(), time.process_time()
    info = VE.play(configs, args.learners, planner.vector_policy())
    runs["vector (this tree)"] = {"wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu,
                                  "outcomes": [outcome(info, b) for b in range(len(configs))]}
    reference = runs[f"old ({args.old})"]["outcomes"]
    print(f"planner, {len(configs)} configurations of {args.scenarios or 'the 72'}, k = {args.learners}; "
          f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, NumPy {np.__version__}")
    print(f"{'':22} {'configurations':>14} {'wall [s]':>9} {'CPU [s]':>8} {'per CPU s':>10} {'same outcomes':>14}")
    for name, run in runs.items():
        same = sum(a == b for a, b in zip(run["outcomes"], reference))
        print(f"{name:22} {len(run['outcomes']):>14} {run['wall']:>9.1f} {run['cpu']:>8.1f} "
              f"{len(run['outcomes']) / run['cpu']:>10.2f} {f'{same}/{len(reference)}':>14}")
    successes = sum(o[0] for o in reference)
    print(f"old planner: {successes}/{len(reference)} successes")


if __name__ == "__main__":
    main()
