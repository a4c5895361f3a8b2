"""How many draws a second the configuration generator checks, and keeps: an older version of the
code against this one, side by side in one run, and whether both write the same file.

    python benchmarks/generator_speed.py                       # --generate 20 --seed 5
    python benchmarks/generator_speed.py --generate 30 --seed 1000 --old 4ae2bec

Each column runs `python -m tools.generator --generate N --seed S --out FILE` (a revision from
before tools/: `python scenarios.py --generate ...`) in a child process, one after the other: the
--old revision's root modules and tools/ (extracted with git archive into a temporary folder),
then this tree's. A draw is checked by every filter it reaches (tools.generator.rejection: the
gap and background checks, the reactive behaviours, coordination.examine's common plans and joint
search, the 5-learner check of a kept one); kept draws need coordination. Reported per column:
draws, kept, wall and CPU seconds (the child's user + system), draws and kept per CPU second, and
whether the JSON written is byte for byte the old one's. On a machine shared with other jobs the
wall time is an upper bound; compare CPU.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from planner_speed import OLD, extract  # noqa: E402


def generate(tree, count, seed, out):
    """The generator of `tree` in a child process: (wall, cpu [s], draws, kept, the JSON's bytes)."""
    new = os.path.isfile(os.path.join(tree, "tools", "generator.py"))      # else a revision from before tools/
    command = ["-m", "tools.generator"] if new else ["scenarios.py"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter()
    done = subprocess.run([sys.executable, *command, "--generate", str(count), "--seed", str(seed), "--out", out],
                          cwd=tree, capture_output=True, text=True)
    wall = time.perf_counter() - wall
    if done.returncode:
        sys.exit(f"error: the generator of {tree} failed:\n{done.stderr.strip()[-2000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    with open(out[:-len(".json")] + ".counts.json") as f:
        counts = json.load(f)
    with open(out, "rb") as f:
        return wall, cpu, counts["draws"], counts["kept"], f.read()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--generate", type=int, default=20, metavar="N", help="configurations to keep (default 20)")
    parser.add_argument("--seed", type=int, default=5, help="the generator's seed (default 5)")
    parser.add_argument("--old", default=OLD, help=f"the revision to compare with (default {OLD})")
    args = parser.parse_args()
    import numpy as np
    runs = {}
    with tempfile.TemporaryDirectory() as folder:
        old_tree = os.path.join(folder, "old")
        os.mkdir(old_tree)
        extract(args.old, old_tree)
        runs[f"old ({args.old})"] = generate(old_tree, args.generate, args.seed, os.path.join(folder, "old.json"))
        runs["this tree"] = generate(ROOT, args.generate, args.seed, os.path.join(folder, "new.json"))
    reference = runs[f"old ({args.old})"][4]
    print(f"tools.generator --generate {args.generate} --seed {args.seed}; {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, NumPy {np.__version__}")
    print(f"{'':16} {'draws':>6} {'kept':>5} {'wall [s]':>9} {'CPU [s]':>8} {'draws/CPU s':>12} {'kept/CPU s':>11} "
          f"{'same file':>10}")
    for name, (wall, cpu, draws, kept, text) in runs.items():
        print(f"{name:16} {draws:>6} {kept:>5} {wall:>9.1f} {cpu:>8.1f} {draws / cpu:>12.2f} {kept / cpu:>11.3f} "
              f"{str(text == reference):>10}")


if __name__ == "__main__":
    main()
