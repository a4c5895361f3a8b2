"""The set Master beside the paper's (MAPS §5.4, "Fleet size"; ours): `python -m research.set_study`.

    python -m research.set_study --jobs 2     # train what is missing, evaluate, write results/set_master.{md,json}
    python -m research.set_study --no-train   # evaluate and tabulate the runs there are

Six settings (VARIANTS), each over 5 seeds (42, 1, 2, 3, 4) with `python train.py`'s default
recipe and budget (55,000 episodes; trained with `--cores 1`, the same numbers as its two cores):

    default              the paper's Master (a fixed concatenation of N_max = 5 vehicles), on the 72
    set                  the set Master (research/set_master.py, --master-arch set), on the 72
    default-on-policy    the paper's Master on the 72, each batch played after the previous update
                         (--no-play-ahead): the set Master's z stays flat when played ahead
    set-on-policy        the set Master on the 72, not played ahead
    default-fresh        the paper's Master, a fresh configuration every episode (--scenarios fresh)
    set-fresh-on-policy  the set Master, a fresh configuration every episode, not played ahead

Every run is evaluated deterministically (evaluate.py's policy, on highway-env) under CONDITIONS:
on the 72 (100 episodes drawn with seed 0, Table 2's protocol) with 3 learners, zero-shot with 4
and 5 (§5.3), with s^M's vehicle slots in a new random order at every decision (shuffled), with
z zero and z random (§5.2.1); and each configuration once of the test split (200 unseen
configurations of 5 vehicles) and of the crowded split (100 of 6 to 8 vehicles, 3 learners:
splits/crowded.json), where the paper's Master reads the first 5 vehicles in Eq. 2's order and the
set Master reads all of them. The evaluations are kept in each run's set_evaluation.json while it
is newer than the checkpoint and the scenario files are the same. Beside them, z_spread: how much
the Master's z varies over the 72's first observations.
"""
import json
import os
import sys

import numpy as np
import torch

import scenarios as S
from evaluate import env_classes, evaluate, load_policy, load_run, make_env
from research.experiments import (ROOT, brief, by_variant_and_seed, cell, file_digest, job_pool, seeds_table,
                                  train_run, write_report)
from train import SEEDS, Parser, atomic_write, entry_point, fail, number

VARIANTS = {"default": "the paper's Master, the 72 (`python train.py`)",
            "set": "the set Master, the 72 (`--master-arch set`)",
            "default-on-policy": "the paper's Master, the 72, not played ahead (`--no-play-ahead`)",
            "set-on-policy": "the set Master, the 72, not played ahead (`--master-arch set --no-play-ahead`)",
            "default-fresh": "the paper's Master, fresh configurations (`--scenarios fresh`)",
            "set-fresh-on-policy": "the set Master, fresh configurations, not played ahead (`--master-arch set "
                                   "--scenarios fresh --no-play-ahead`)"}
PAIRS = [("default", "set"), ("default-on-policy", "set-on-policy"),    # either Master, trained alike, but
         ("default-fresh", "set-fresh-on-policy")]                      # the last: played ahead or not
SEEDS_STUDY = [42, 1, 2, 3, 4]
SPLITS = {"72": None, "test": os.path.join(ROOT, "splits", "test.json"),
          "crowded": os.path.join(ROOT, "splits", "crowded.json")}
EPISODES, SEED = 100, 0     # on the 72: Table 2's protocol
CONDITIONS = [   # (name, scenario set of SPLITS, learners (None: the run's), z, s^M's slots shuffled)
    ("k3", "72", None, "trained", False), ("k4", "72", 4, "trained", False), ("k5", "72", 5, "trained", False),
    ("shuffled", "72", None, "trained", True), ("zero", "72", None, "zero", False),
    ("random", "72", None, "random", False), ("test", "test", None, "trained", False),
    ("crowded", "crowded", None, "trained", False)]
GOAL_TEST_GAIN, GOAL_ZERO_SHOT, GOAL_CROWDED_GAP = 0.20, 0.85, 0.10   # the set Master's targets


def shuffled(policy, features, seed):
    """policy reading s^M with its vehicles' slots in a random order, drawn anew at every decision
    from a generator seeded `seed`: the concatenated Master reads each vehicle's approach from its
    slot (Eq. 2), the set Master reads none."""
    rng = np.random.default_rng(seed)

    def play(obs, env):
        slots = obs["master"].reshape(-1, features)
        return policy({**obs, "master": slots[rng.permutation(len(slots))].reshape(-1)}, env)
    return play


def evaluate_set_run(out):
    """{condition: §4.4 metrics (brief)} of run folder `out` under CONDITIONS, and "train": its
    summary.json; cached in out/set_evaluation.json (module docstring)."""
    torch.set_num_threads(1)
    cache = f"{out}/set_evaluation.json"
    key = {"episodes": EPISODES, "seed": SEED, **{name: file_digest(path) for name, path in SPLITS.items() if path}}
    saved = {}
    if os.path.isfile(cache) and os.path.getmtime(cache) >= os.path.getmtime(f"{out}/checkpoint.pt"):
        with open(cache) as f:
            saved = json.load(f)
    if saved.get("key") != key:
        scenarios = {name: S.load_scenarios(path) if path else S.configurations() for name, path in SPLITS.items()}
        results = {}
        with torch.no_grad():
            for name, split, learners, proto, shuffle in CONDITIONS:
                cfg, policy = load_policy(out, proto, SEED)
                if shuffle:
                    policy = shuffled(policy, env_classes(cfg)[0].features, SEED)
                env = make_env(cfg, scenarios[split], learners)
                results[name] = brief(evaluate(env, policy, EPISODES, SEED, each=split != "72"))
        saved = {"key": key, "results": results}
        atomic_write(cache, lambda f: json.dump(saved, f))
    with open(f"{out}/summary.json") as f:
        return {**saved["results"], "z_spread": z_spread(out), "train": json.load(f)}


def z_spread(out):
    """How much the Master's deterministic z varies with the state: the standard deviation over the
    72's first observations of each of z's d numbers, averaged. A z that hardly moves tells the
    Workers little, whatever they learned to read from it."""
    cfg, master, _ = load_run(out)
    env = make_env(cfg, S.configurations())
    obs = np.stack([env.reset(options={"scenario": s})[0]["master"] for s in S.configurations()])
    with torch.no_grad():
        return float(master(torch.as_tensor(obs)).std(0).mean())


SR = lambda name: (lambda r: r[name]["success_rate"])
COLUMNS = [   # (header, metric of one run's results, shown in %)
    ("SR, the 72", SR("k3"), True),
    ("collisions / 100, the 72", lambda r: 100 * r["k3"]["collisions"] / r["k3"]["episodes"], False),
    ("SR, test split (200 unseen)", SR("test"), True), ("SR, 6 to 8 vehicles (100 unseen)", SR("crowded"), True),
    ("zero-shot SR, 4 learners", SR("k4"), True), ("zero-shot SR, 5 learners", SR("k5"), True),
    ("SR, vehicles shuffled", SR("shuffled"), True), ("SR, z zero", SR("zero"), True),
    ("SR, z random", SR("random"), True), ("z spread over the 72", lambda r: r["z_spread"], False),
    ("train wall [s]", lambda r: r["train"]["wall_seconds"], False),
    ("train CPU [s]", lambda r: r["train"]["cpu_seconds"], False)]


def summary_lines(runs):
    """The study's table (results/set_master.md, docs/set_master.md): a row per variant with runs,
    mean ± 95% CI over its seeds."""
    groups = by_variant_and_seed(runs)
    rows = [(VARIANTS[v], ", ".join(seed for seed, _ in groups[v]), [r for _, r in groups[v]])
            for v in VARIANTS if v in groups]
    return seeds_table("Master, trained on", rows, COLUMNS)


def goal_lines(runs):
    """The set Master's targets, each against what was measured: means over seeds, per pair of
    runs trained alike (PAIRS) that both have runs."""
    groups = {v: [r for _, r in pairs] for v, pairs in by_variant_and_seed(runs).items()}
    mean = lambda v, name: 100 * float(np.mean([r[name]["success_rate"] for r in groups[v]]))
    lines = ["| target | trained on | measured (means over seeds) | met |", "|---|---|---|:---:|"]
    for concat, set_ in PAIRS:
        if not (concat in groups and set_ in groups):
            continue
        where = {"default": "the 72", "default-on-policy": "the 72, not played ahead",
                 "default-fresh": "fresh configurations (the paper's Master played ahead)"}[concat]
        test, gain = mean(set_, "test"), mean(set_, "test") - mean(concat, "test")
        gap = mean(set_, "crowded") - test
        rows = [(f"SR on the test split ≥ {100 * GOAL_TEST_GAIN:.0f} points above the paper's Master",
                 f"{test:.1f}% against {mean(concat, 'test'):.1f}%: {gain:+.1f} points", gain >= 100 * GOAL_TEST_GAIN),
                (f"zero-shot SR with 5 learners ≥ {100 * GOAL_ZERO_SHOT:.0f}%",
                 f"{mean(set_, 'k5'):.1f}% (the paper's Master: {mean(concat, 'k5'):.1f}%)",
                 mean(set_, "k5") >= 100 * GOAL_ZERO_SHOT),
                (f"SR on 6 to 8 vehicles within {100 * GOAL_CROWDED_GAP:.0f} points of 5 vehicles (the test split)",
                 f"{mean(set_, 'crowded'):.1f}% against {test:.1f}%: {gap:+.1f} points", gap >= -100 * GOAL_CROWDED_GAP)]
        lines += [f"| {target} | {where} | {measured} | {'yes' if met else 'no'} |" for target, measured, met in rows]
    return lines


def seed_lines(runs):
    """Every run's row (results/set_master.md)."""
    lines = ["| run | " + " | ".join(header for header, _, _ in COLUMNS) + " |", "|---|" + "---:|" * len(COLUMNS)]
    for out, r in runs.items():
        lines.append(f"| {os.path.basename(out)} | " + " | ".join(cell([f(r)], percent) for _, f, percent in COLUMNS)
                     + " |")
    return lines


def study(seeds, jobs, root, train=True):
    """Train what is missing (train=True), evaluate every run, write results/set_master.{md,json}."""
    runs = [(v, s, f"{root}/{v}-seed{s}") for v in VARIANTS for s in seeds]
    if not train:
        runs = [r for r in runs if os.path.isfile(f"{r[2]}/summary.json")]
        if not runs:
            fail(f"no finished runs under {root} (run without --no-train)")
    with job_pool(jobs) as map_jobs:
        outs = map_jobs(train_run, runs)
        results = dict(zip(outs, map_jobs(evaluate_set_run, outs)))
    lines = ["# The set Master beside the paper's: the tables", "",
             f"`python -m research.set_study --seeds {' '.join(map(str, seeds))}{'' if train else ' --no-train'}`: "
             "each run of python train.py's default recipe and budget; evaluations as research/set_study.py's "
             "docstring says (on the 72: 100 episodes, seed 0; the splits: each configuration once). "
             "The write-up is in docs/set_master.md.", "",
             *summary_lines(results), "", *goal_lines(results), "", *seed_lines(results)]
    write_report("set_master", lines, {"runs": results})


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m research.set_study")
    parser.add_argument("--seeds", type=number(int, SEEDS), nargs="+", default=SEEDS_STUDY)
    parser.add_argument("--jobs", type=number(int, "[1, inf)"), default=2, help="parallel training processes")
    parser.add_argument("--root", default="runs/set", help="where the run folders go")
    parser.add_argument("--no-train", action="store_true", help="only evaluate and tabulate the runs that exist")
    args = parser.parse_args(argv)
    study(args.seeds, args.jobs, args.root, not args.no_train)
    return 0


if __name__ == "__main__":
    sys.exit(main())
