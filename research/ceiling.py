"""The ceiling at scale: MAPS's networks taught by the margin planner (DAgger) on fresh configurations.

    python -m research.ceiling                              # every run of RUNS, seed 42
    python -m research.ceiling --runs dagger dagger-sees-all --seeds 42 43
    python -m research.ceiling --no-train                   # tabulate the runs that have finished

What bounds MAPS on configurations it has not seen? RL fits about half of its training
configurations and generalizes worse than it fits (docs/scaling.md); supervised learning on a pool
of 1,000 configurations fits its labels and overfits the pool (docs/levers.md). Here the learning
signal is the best one there is, and a pool to overfit there is none: the Master and the Workers
are trained end to end to copy the margin planner (tools/planner.py with planner.MARGIN: its plans
keep a gap, so a copy that is right on most decisions need not collide on the others), by DAgger
(research/imitate.py) on a fresh configuration every episode (`--scenarios fresh`), for
EPISODES episodes. Then:

    the paper's Worker (own state and z) fits the planner unseen      the proto-plan is no bound;
    the full view (--worker-sees-all) does and the paper's does not    the proto-plan channel is;
    neither does                                                       the teacher or the network size is;

and d = 8, 16 ask whether a wider channel carries more. The planner also knows every vehicle's
route, which the paper's observation (Eqs. 2-4) does not hold: a copy that sees all of it
(`--worker-sees-all --route-obs`) asks whether what the teacher decides on is observable. The SR
with z random and zero says what z carries; RL from the copy (`--init-from`, the recipe
on fresh configurations) whether reward improves on it. The DAgger runs label a quarter of the learned rounds' states and keep the newest
200,000 labels (DAGGER: the planner is most of a run's cost). Each run is `python -m
research.train --seed S --out <root>/<run>-seedS <flags>`, evaluated as research.experiments.
evaluate_run does (the 72: 100 uniform draws, seed 0, 3 and 5 learners, z random and zero; each
configuration of splits/test.json once, 3 and 5; each of the fresh set, splits/fresh.json, once,
per label, as research.scaling does), beside the teacher, the planner and the rule policy on the
same episodes (research.experiments.evaluate_reference; on the fresh set
research.scaling.fresh_references). Writes results/ceiling.md and .json; `python -m
research.tables` renders docs/ceiling.md's table from the JSON.
"""
import json
import os
import shlex
import sys

import numpy as np

from train import SEEDS, Parser, entry_point, fail, number
from research import experiments as X
from research import scaling as Z
from research import train as research_train

EPISODES = 100_000      # DAgger episodes of each imitation run: fresh configurations, never a pool
RL_EPISODES = 10_000    # the recipe's budget, for RL from the copy
ROUTE_EPISODES = 20_000  # the route-observing copy's DAgger episodes (the copies' training fit is flat from ~5,000)
DAGGER = ["--preset", "paper", "--imitate", "--teacher", "planner-margin", "--scenarios", research_train.FRESH,
          "--imitate-episodes", str(EPISODES), "--imitate-round", "512", "--lockstep", "256",
          "--imitate-replay", "200000", "--imitate-fit-steps", "300", "--imitate-label-share", "0.25"]
RUNS = {   # name: (what it is, its train flags for (root, seed))
    "dagger": ("the paper's Workers (own state and z), d = 4", lambda root, seed: DAGGER),
    "dagger-sees-all": ("the full-view diagnostic: each Worker also reads s^M (`--worker-sees-all`)",
                        lambda root, seed: [*DAGGER, "--worker-sees-all"]),
    "dagger-rl": (f"RL from the copy: the recipe from the `dagger` run (`--init-from`, `--no-obs-norm`: "
                  f"the imitation has none), {RL_EPISODES:,} episodes on fresh configurations",
                  lambda root, seed: ["--no-obs-norm", "--init-from", f"{root}/dagger-seed{seed}", "--scenarios",
                                      research_train.FRESH, "--cycles", "1", "--episodes-per-cycle", str(RL_EPISODES)]),
    "dagger-sees-all-route": (f"the full view and every vehicle's route (`--worker-sees-all --route-obs`: all the "
                              f"planner knows), {ROUTE_EPISODES:,} episodes",
                              lambda root, seed: [*DAGGER, "--worker-sees-all", "--route-obs", "--imitate-episodes",
                                                  str(ROUTE_EPISODES)]),
    "dagger-d16": ("the paper's Workers, d = 16 (`--proto-dim 16`)", lambda root, seed: [*DAGGER, "--proto-dim", "16"]),
    "dagger-d8": ("the paper's Workers, d = 8 (`--proto-dim 8`)", lambda root, seed: [*DAGGER, "--proto-dim", "8"]),
}
REFERENCES = ["planner-margin", "planner", "rule"]      # research.experiments.REFERENCES, the teacher first


def label_accuracy(out):
    """The share of the kept labels the copy agrees with after its last fit (updates.jsonl), or
    None for a run that is not an imitation."""
    last = None
    with open(f"{out}/updates.jsonl") as f:
        for line in f:
            last = json.loads(line).get("imitate/accuracy", last)
    return last


FRESH_COLUMNS = [   # the fresh set (research.scaling.FRESH_SET): all of it, and the configurations that need coordination
    ("SR, fresh set", lambda r: Z.pooled(r["fresh"]) if "fresh" in r else np.nan, True),
    ("SR, fresh set, needs coordination", lambda r: Z.pooled(r["fresh"], ["coordination"]) if "fresh" in r else np.nan,
     True)]
COLUMNS = [   # (header, metric of one run's record, shown in %): the tables of results/ceiling.md and docs/ceiling.md
    ("training episodes", lambda r: r["training"]["train_episodes"], False),
    ("label accuracy (last fit)", lambda r: np.nan if r.get("label_accuracy") is None else r["label_accuracy"], True),
    ("training fit (last 10%)", lambda r: r["training"]["fit"], True),
    ("SR, the 72", lambda r: r["k3"]["success_rate"], True),
    ("SR, test split", lambda r: r["split"]["k3"]["success_rate"], True),
    ("collisions / 100, test split", lambda r: 100 * r["split"]["k3"]["collisions"] / r["split"]["k3"]["episodes"],
     False),
    ("zero-shot SR (5), test split", lambda r: r["split"]["k5"]["success_rate"], True),
    *FRESH_COLUMNS,
    ("SR, z random, the 72", lambda r: r["random"]["success_rate"], True),
    ("SR, z zero, the 72", lambda r: r["zero"]["success_rate"], True),
    ("CPU [s]", lambda r: np.nan if r["training"]["cpu_seconds"] is None else r["training"]["cpu_seconds"], False)]
REFERENCE_COLUMNS = [   # the same measures for a reference policy, where they apply
    ("SR, the 72", lambda r: r["k3"]["success_rate"], True),
    ("SR, test split", lambda r: r["split"]["k3"]["success_rate"], True),
    ("collisions / 100, test split", lambda r: 100 * r["split"]["k3"]["collisions"] / r["split"]["k3"]["episodes"],
     False),
    ("zero-shot SR (5), test split", lambda r: r["split"]["k5"]["success_rate"], True), *FRESH_COLUMNS]


def ceiling_lines(data):
    """The tables of docs/ceiling.md and results/ceiling.md: each run over its seeds, then the
    references on the same episodes."""
    found = {}
    for r in data["runs"].values():
        found.setdefault(r["run"], []).append(r)
    rows = [(f"{name}: {RUNS[name][0]}", ", ".join(str(r["seed"]) for r in sorted(found[name], key=lambda r: r["seed"])),
             found[name]) for name in RUNS if name in found]
    refs = [(X.REFERENCES[name][0], "–", [data["references"][name]]) for name in REFERENCES if name in data["references"]]
    missing = [name for name in RUNS if name not in found]
    return [f"`{data['command']}`. The DAgger runs' flags: `{' '.join(DAGGER)}`.", "",
            *X.seeds_table("run", rows, COLUMNS),
            *(["", f"Not in these results (not run): {', '.join(missing)}."] if missing else []), "",
            "The references, on the same episodes:", "", *X.seeds_table("policy", refs, REFERENCE_COLUMNS)]


def report_lines(data):
    """results/ceiling.md."""
    return ["# The ceiling at scale: the margin planner copied on fresh configurations", "",
            f"Evaluation: {data['eval_episodes']} deterministic episodes drawn uniformly from the 72 with seed 0, and "
            f"each configuration of {data['split']} once; 3 learners, zero-shot 5; each of {data['fresh']} once, 3 "
            "learners (SR over all of it, and over those that need coordination). Label accuracy: the copy's agreement "
            "with the teacher on the labels it keeps, after its last fit. Training fit: the success rate of the last "
            "10% of the training episodes (fresh configurations, the copy driving). Mean ± 95% CI over seeds "
            "(Student t).", "", *ceiling_lines(data)]


def ceiling(names, seeds, jobs, root, train=True, eval_episodes=100, split=research_train.TEST_SPLIT,
            command="python -m research.ceiling", fresh=Z.FRESH_SET):
    """Train (unless train=False) and evaluate every (run, seed) in RUNS' order, each seed's runs
    together (dagger-rl starts from its seed's dagger run), on the 72, `split` and the fresh set
    `fresh`, and the references (REFERENCES, on the fresh set too:
    research.scaling.fresh_references); write results/ceiling.md and .json."""
    runs = {}
    for seed in seeds:
        chosen = [n for n in RUNS if n in names and (train or os.path.isfile(f"{root}/{n}-seed{seed}/summary.json"))]
        if chosen:
            results = X.run_variants(chosen, [seed], jobs, root, train, None, eval_episodes, split,
                                     flags={n: RUNS[n][1](root, seed) for n in chosen}, fresh=fresh)
            for out, evaluation in results.items():
                name = os.path.basename(out).rsplit("-seed", 1)[0]
                runs[out] = {"run": name, **Z.run_record(out, name, research_train.FRESH, None, seed, evaluation),
                             "label_accuracy": label_accuracy(out)}
    if not runs:
        fail(f"no finished runs under {root} (run without --no-train)")
    references = X.reference_metrics(REFERENCES, split, jobs, f"{root}/references.json")
    for name, by_class in Z.fresh_references(fresh, f"{root}/fresh-references.json", REFERENCES).items():
        references[name]["fresh"] = by_class
    data = {"command": command, "eval_episodes": eval_episodes, "split": Z.relative(split),
            "split_sha256": X.file_digest(split), "fresh": Z.relative(fresh), "fresh_sha256": X.file_digest(fresh),
            "runs": runs, "references": references}
    X.write_report("ceiling", report_lines(data), data)
    return data


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m research.ceiling")
    parser.add_argument("--runs", nargs="+", choices=list(RUNS), default=list(RUNS),
                        help="; ".join(f"{n}: {what}" for n, (what, _) in RUNS.items()))
    parser.add_argument("--seeds", type=number(int, SEEDS), nargs="+", default=[42])
    parser.add_argument("--jobs", type=number(int, "[1, inf)"), default=1,
                        help="parallel processes (the training runs, then the evaluations)")
    parser.add_argument("--root", default="runs/ceiling", help="where the run folders go")
    Z.add_evaluation_arguments(parser)
    args = parser.parse_args(argv)
    Z.check_split(args.split)
    Z.check_split(args.fresh_set, "--fresh-set", labelled=True)
    if "dagger-rl" in args.runs and "dagger" not in args.runs and not args.no_train:
        missing = [s for s in args.seeds if not os.path.isfile(f"{args.root}/dagger-seed{s}/summary.json")]
        if missing:
            fail(f"--runs dagger-rl starts from the dagger run of its seed: add dagger (none under {args.root} for "
                 f"seed {', '.join(map(str, missing))})")
    command = " ".join(["python -m research.ceiling", *map(shlex.quote, sys.argv[1:] if argv is None else argv)])
    ceiling(args.runs, args.seeds, args.jobs, args.root, not args.no_train, args.eval_episodes,
            os.path.abspath(args.split), command, os.path.abspath(args.fresh_set))
    return 0


if __name__ == "__main__":
    sys.exit(main())
