"""Regenerate the reported results: Table 2's MAPS row and the zero-shot test, over seeds.

    python experiments.py table2                  # 5 seeds x {paper, imitate}, 2 processes
    python experiments.py table2 --seeds 42 1     # fewer seeds, for a quick look

Each run is `python train.py --seed S --out runs/table2/<variant>-seedS [flags]`; each is then
evaluated deterministically (evaluate.py: 100 episodes, seed 0) with 3 learners, with 5
(zero-shot, §5.3) and with z replaced by random and zero (§5.2.1). Writes results/table2.md (every
seed, then the mean and a 95% confidence interval over seeds) and results/table2.json.
"""
import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch

import env as E
import scenarios as S
from evaluate import evaluate, load_run, maps_policy

VARIANTS = {
    "paper": ("MAPS, the paper's configuration (`python train.py`)", []),
    "imitate": ("MAPS by imitation of the rule policy (`--imitate`; not the paper's method)", ["--imitate"]),
}
T_95 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26}  # t_{0.975, n-1}


def train_run(args):
    variant, seed, out = args
    if not os.path.isfile(f"{out}/summary.json"):
        cmd = [sys.executable, "train.py", "--seed", str(seed), "--out", out, "--no-progress", *VARIANTS[variant][1]]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


def evaluate_run(out, episodes=100, seed=0):
    """The evaluations reported for one run folder."""
    torch.set_num_threads(1)
    cfg, master, worker = load_run(out)
    results = {}
    with torch.no_grad():
        for key, learners, proto in (("k3", cfg["learners"], "trained"), ("k5", 5, "trained"),
                                     ("random", cfg["learners"], "random"), ("zero", cfg["learners"], "zero")):
            env = E.IntersectionEnv(S.configurations(), learners)
            results[key] = evaluate(env, maps_policy(master, worker, proto, np.random.default_rng(seed)), episodes, seed)
    with open(f"{out}/summary.json") as f:
        results["train"] = json.load(f)
    return results


def mean_ci(values):
    values = np.asarray([v for v in values if v == v], float)   # drop NaN
    if len(values) < 2:
        return f"{values.mean():.3g}" if len(values) else "n/a"
    half = T_95.get(len(values) - 1, 1.96) * values.std(ddof=1) / np.sqrt(len(values))
    return f"{values.mean():.3g} ± {half:.2g}"


COLUMNS = [("training collisions (Phase 2; --imitate: its 600 episodes)", lambda r: r["train"]["train_collisions"]),
           ("Phase 1 episodes", lambda r: r["train"]["phase1_episodes"]),
           ("eval collisions (100)", lambda r: r["k3"]["collisions"]),
           ("eval SR", lambda r: r["k3"]["success_rate"]),
           ("ATT [steps]", lambda r: r["k3"]["avg_travel_time"]),
           ("R", lambda r: r["k3"]["mean_reward"]),
           ("zero-shot SR (5 learners)", lambda r: r["k5"]["success_rate"]),
           ("SR, z random", lambda r: r["random"]["success_rate"]),
           ("SR, z zero", lambda r: r["zero"]["success_rate"]),
           ("train wall [s]", lambda r: r["train"]["wall_seconds"])]


def table2(seeds, jobs, root):
    jobs_list = [(v, s, f"{root}/{v}-seed{s}") for v in VARIANTS for s in seeds]
    with ProcessPoolExecutor(jobs) as pool:
        outs = list(pool.map(train_run, jobs_list))
        evaluations = list(pool.map(evaluate_run, outs))
    results = {out: r for out, r in zip(outs, evaluations)}
    rule = {k: evaluate(E.IntersectionEnv(S.configurations(), k), S.rule_policy, 100, 0) for k in (3, 5)}
    lines = ["# Table 2 (MAPS row) and the zero-shot test, reproduced", "",
             f"`python experiments.py table2 --seeds {' '.join(map(str, seeds))}`; evaluation: 100 deterministic "
             "episodes drawn uniformly from the 72 configurations with seed 0. Paper (one seed, 42): 21 training "
             "collisions, 0 evaluation collisions, ATT 7.8, zero-shot SR 94%.", ""]
    header = "| run | " + " | ".join(c for c, _ in COLUMNS) + " |"
    rule_row = (f"| rule-based reference policy (privileged; not learned) | – | – | {rule[3]['collisions']} | "
                f"{rule[3]['success_rate']:.2f} | {rule[3]['avg_travel_time']:.2f} | {rule[3]['mean_reward']:.1f} | "
                f"{rule[5]['success_rate']:.2f} | – | – | – |")
    for variant, (title, _) in VARIANTS.items():
        rows = [(s, results[f"{root}/{variant}-seed{s}"]) for s in seeds]
        lines += [f"## {title}", "", header, "|" + "---|" * (len(COLUMNS) + 1)]
        for seed, r in rows:
            lines.append(f"| seed {seed} | " + " | ".join(f"{f(r):.3g}" for _, f in COLUMNS) + " |")
        lines.append("| **mean ± 95% CI** | " + " | ".join(mean_ci([f(r) for _, r in rows]) for _, f in COLUMNS) + " |")
        lines += [rule_row, ""]
    os.makedirs("results", exist_ok=True)
    with open("results/table2.md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open("results/table2.json", "w") as f:
        json.dump({"runs": results, "rule": rule}, f, indent=1)
    print("\n".join(lines))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t2 = sub.add_parser("table2", help="Table 2's MAPS row and zero-shot over seeds")
    t2.add_argument("--seeds", type=int, nargs="+", default=[42, 1, 2, 3, 4])
    t2.add_argument("--jobs", type=int, default=2, help="parallel training processes")
    t2.add_argument("--root", default="runs/table2", help="where the run folders go")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    table2(args.seeds, args.jobs, args.root)
    return 0


if __name__ == "__main__":
    sys.exit(main())
