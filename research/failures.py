"""Where `python train.py`'s default fails: each of the 72 configurations played once, per seed, and how it fails.

    python -m research.failures                                  # seeds 42 1 2 3 4 of `python train.py`
    python -m research.failures --seeds 42 1 --root runs/failures
    python -m research.failures --no-train                       # tabulate the runs that have finished

Each seed's run is `python train.py --seed S --out <root>/seedS --preset default --cores 1` (the
tutorial's run, the default, on one core: the same numbers as its `--cores 2`; research.experiments'
variant "default", trained by its train_run: unless its folder holds a finished run, continued from
its checkpoint when it was interrupted). Each run then plays every one of the 72 configurations
once, deterministically (§4.2.4: the Master's mean z, the Workers' argmax action), on highway-env,
in the order of scenarios.configurations(): evaluate.py's `--each` protocol (`python evaluate.py
RUN --each` prints the same SR, collisions and time-outs). Per configuration it records the outcome
(success; collision: some vehicle crashed, the episode ends at once, §3.5.3 (i); time-out: a
learner still on the road after MAX_STEPS decisions, §3.5.3 (iii)), the decisions taken, and for
a collision every vehicle that crashed (env.IntersectionEnv's cars: body.crashed after the
episode) by its index in the scenario's vehicle list (0-based; in the 72, learners 0-2 and
background 3-4), its approach, turn, start and whether a Worker drove it, with the vehicles it
touched (Touching: highway-env says that a vehicle crashed, not into whom).

Writes results/failures.json (the configurations; per seed, per configuration) and
results/failures.md: the summary (per seed SR, collisions and time-outs; the configurations every
seed fails and those none does; how often the configurations with a background vehicle behind a
learner on its approach fail, and the others; which vehicles collide: learner with learner or
with background, by turns and relative approach, so the four rotations of a base scenario count
alike; the failures per base scenario), then one row per configuration, one column per seed,
the most-failed first. `python -m research.tables` renders the summary into docs/failures.md.
"""
import collections
import dataclasses
import json
import os
import shlex
import sys

import torch

import env as E
import scenarios as S
from evaluate import load_policy, make_env, play_episodes, summarize
from research import experiments as X
from train import SEEDS, Config, Parser, entry_point, fail, number, parse_args, read_episodes, success_rate

TRAIN_FLAGS = X.VARIANTS["default"][1]   # on top of `python train.py --seed S --out DIR`: the tutorial's run,
# the default (on one core: the same numbers)
configurations = S.configurations      # what each run plays, each once (the tests swap in a few)
RELATION = {0: "on the same approach, {order} {a}", 1: "from {a}'s left", 2: "from the opposite approach",
            3: "from {a}'s right"}       # where b comes from, seen by a: quarter turns N -> E -> S -> W from a's approach
TOP_PAIRS = 10         # the movement pairs the summary lists
SAME_NUMBERS = {"out", "force", "progress", "checkpoint_seconds", "cores"}   # settings that leave a run's numbers


# --- playing each configuration once -----------------------------------------------------------
def scenario_indices(scenario, n_learners):
    """The index in scenario.vehicles of each of the env's cars (env.select_learners keeps the
    scenario's order and leaves out the learners past k)."""
    kept = [v for v, _ in E.select_learners(scenario.vehicles, n_learners)]
    return [i for i, v in enumerate(scenario.vehicles) if any(v is u for u in kept)]


class Touching(E.RouteVehicle):
    """env.py's RouteVehicle that also keeps the vehicles it collided with (`touched`): highway-env
    marks both of two vehicles that collide `crashed` but not with whom, which a collision of three
    or more leaves open. It checks as RoadObject.handle_collisions does (an overlap now, or one
    within the step that pushes the two apart) and steps alike."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.touched = []

    def handle_collisions(self, other, dt=0):
        super().handle_collisions(other, dt)
        if other is self or not (self.check_collisions or other.check_collisions) or not (
                self.collidable and other.collidable and self.solid and other.solid):
            return
        intersecting, will_intersect, _ = self._is_colliding(other, dt)
        if (intersecting or will_intersect) and other not in self.touched:
            self.touched.append(other)
            other.touched.append(self)


def crashed_cars(env):
    """The vehicles of the episode env (its vehicles Touching) just played that crashed: index in
    the scenario, approach, turn, learner (a Worker drove it), distance (its start, metres before
    the entry) and "with": the indices of the vehicles it collided with."""
    index = {id(car.body): i for i, car in zip(scenario_indices(env.scenario, env.n_learners), env.cars)}
    return [{"index": index[id(car.body)], "approach": car.approach, "turn": car.turn, "learner": car.learner,
             "distance": env.scenario.vehicles[index[id(car.body)]].distance,
             "with": sorted(index[id(other)] for other in car.body.touched if other.crashed)}
            for car in env.cars if car.body.crashed]


def outcomes(env, policy):
    """({configuration: {"outcome", "steps", "crashed"}}, §4.4 metrics) of `policy` playing each of
    env.scenarios once (evaluate.play_episodes with each=True: the metrics are evaluate.evaluate's),
    env's vehicles made Touching. outcome: "success", "collision" or "timeout"; steps: the decisions
    taken; crashed: crashed_cars for a collision, [] otherwise."""
    if not issubclass(env.vehicle_class, E.RouteVehicle):
        raise ValueError(f"the env's vehicles are {env.vehicle_class.__name__}, not env.RouteVehicle")
    env.vehicle_class = Touching
    records, finals = {}, []
    for info in play_episodes(env, policy, None, 0, each=True):
        outcome = "success" if info["success"] else "collision" if info["collision"] else "timeout"
        records[info["scenario"]] = {"outcome": outcome, "steps": info["steps"],
                                     "crashed": crashed_cars(env) if outcome == "collision" else []}
        finals.append(info)
    return records, summarize(finals, env.n_learners)


def evaluate_run(out, scenarios):
    """outcomes() of run folder `out`'s deterministic policy (z trained) on `scenarios`, with its learners."""
    torch.set_num_threads(1)
    with torch.no_grad():
        cfg, policy = load_policy(out)
        return outcomes(make_env(cfg, scenarios), policy)


# --- reading the records --------------------------------------------------------------------------
def vehicle_label(car):
    """L1 N-left: learner (L) or background (B), its index in the scenario, approach and turn."""
    return f"{'L' if car['learner'] else 'B'}{car['index']} {car['approach']}-{car['turn']}"


def cell(record):
    """A table cell: ok, T (a time-out) or C: each two vehicles that collided, x between them, ; between pairs."""
    if record["outcome"] != "collision":
        return {"success": "ok", "timeout": "T"}[record["outcome"]]
    paired = {i for pair in pairs(record) for i in (pair[0]["index"], pair[1]["index"])}
    alone = [car for car in record["crashed"] if car["index"] not in paired]      # none: every crash has a partner
    return "C: " + "; ".join([f"{vehicle_label(a)} x {vehicle_label(b)}" for a, b in pairs(record)]
                             + [vehicle_label(car) for car in alone])


def role(car):
    return "learner" if car["learner"] else "background"


def kind(a, b):
    """learner-learner, learner-background or background-background."""
    return "-".join(sorted((role(a), role(b)), key=["learner", "background"].index))


def movement_pair(a, b):
    """Two crashed vehicles as their roles, turns and where one comes from seen by the other (on
    the same approach: whether it started behind or ahead of it): the same in every rotation of a
    configuration (learner first; of two alike, the ordering that reads first)."""
    def said(a, b):
        quarter = (E.APPROACHES.index(b["approach"]) - E.APPROACHES.index(a["approach"])) % 4
        ra, rb = role(a), role(b)
        first, second = (ra, rb) if ra != rb else ("first", "second")
        return (ra != "learner", f"{ra} {a['turn']} x {rb} {b['turn']}, the {second} "
                + RELATION[quarter].format(a=f"the {first}", order="behind" if b["distance"] > a["distance"] else
                                           "ahead of"))
    return min(said(a, b), said(b, a))[1]


def pairs(record):
    """Each two vehicles that collided in a record, (a, b) with a's index the lower."""
    by_index = {car["index"]: car for car in record["crashed"]}
    return [(car, by_index[j]) for car in record["crashed"] for j in car["with"] if j > car["index"]]


def failed_by(data):
    """{configuration: [the seeds whose run fails it]}, in the order the runs played them."""
    return {c["name"]: [seed for seed, run in data["runs"].items() if run["outcomes"][c["name"]]["outcome"] != "success"]
            for c in data["configurations"]}


def behind(configuration):
    """B4 behind L0, ...: each background vehicle that starts behind a learner on the learner's
    approach (it holds 20 m/s and reacts to nobody: the learner ahead of it cannot slow down for
    long), of a configuration as scenarios.to_json writes it; '–' when none does."""
    vs = configuration["vehicles"]
    found = [f"B{j} behind L{i}" for i, a in enumerate(vs) for j, b in enumerate(vs) if a["learner"] and
             not b["learner"] and a["approach"] == b["approach"] and b["distance"] > a["distance"]]
    return ", ".join(found) or "–"


def seed_lines(data):
    """Per seed: SR, collisions and time-outs on the configurations, each once."""
    lines = ["| seed | SR | collisions | time-outs | training SR (last 500 episodes) |", "|---|---:|---:|---:|---:|"]
    for seed, run in data["runs"].items():
        m = run["metrics"]
        lines.append(f"| {seed} | {100 * m['success_rate']:.1f}% ({round(m['success_rate'] * m['episodes'])} of "
                     f"{m['episodes']}) | {m['collisions']} | {m['timeouts']} | "
                     f"{100 * run['training']['success_last_500']:.1f}% |")
    return lines


def summary_lines(data):
    """The summary of results/failures.md and docs/failures.md: per seed, the configurations every
    seed and no seed fails, which vehicles collide, and the failures per base scenario."""
    failing, runs = failed_by(data), data["runs"]
    n, seeds = len(data["configurations"]), len(runs)
    chased = {c["name"] for c in data["configurations"] if behind(c) != "–"}
    share = lambda group: sum(len(failing[name]) for name in group) / (seeds * len(group)) if group else float("nan")
    every = [name for name, f in failing.items() if len(f) == seeds]
    none = [name for name, f in failing.items() if not f]
    collisions = [r for run in runs.values() for r in run["outcomes"].values() if r["outcome"] == "collision"]
    kinds = collections.Counter(kind(a, b) for r in collisions for a, b in pairs(r))
    moves = collections.Counter(movement_pair(a, b) for r in collisions for a, b in pairs(r))
    where = collections.defaultdict(set)
    for run in runs.values():
        for name, r in run["outcomes"].items():
            for a, b in pairs(r):
                where[movement_pair(a, b)].add(name)
    crowded = sum(len(r["crashed"]) > 2 for r in collisions)
    pair_count = sum(len(pairs(r)) for r in collisions)
    rear_ends = sum(c for m, c in moves.items() if m.endswith("the background on the same approach, behind the learner"))
    turns = collections.Counter(car["turn"] for r in collisions for pair in pairs(r) for car in pair if car["learner"])
    bases = collections.Counter()
    for name, f in failing.items():
        bases[name.rsplit("-r", 1)[0]] += len(f)
    rotations = collections.Counter(c["name"].rsplit("-r", 1)[0] for c in data["configurations"])
    lines = [f"`{data['command']}`: each of the {n} configurations once, seeds {', '.join(runs)}.", "",
             *seed_lines(data), "",
             f"Failed by every seed: {len(every)} of {n}" + (f" ({', '.join(every)})" if every else "") + ". "
             f"Failed by no seed: {len(none)}. Failed by some seeds only: {n - len(every) - len(none)}.", "",
             f"{len(chased)} of the {n} start a background vehicle behind a learner on its approach (it holds 20 m/s "
             f"and reacts to nobody): the seeds fail {100 * share(chased):.0f}% of their episodes, and "
             f"{100 * share(set(failing) - chased):.0f}% of the others'.", "",
             f"Who collides: {len(collisions)} collisions over the seeds, {crowded} of them of three or more vehicles; "
             f"{pair_count} pairs of vehicles that touched:", "",
             "| vehicles | pairs |", "|---|---:|",
             *[f"| {k} | {c} |" for k, c in kinds.most_common()], "",
             f"{rear_ends} of the {pair_count} pairs are a background vehicle and the learner it started behind on their "
             f"approach (a rear-end). The learners in the pairs ({sum(turns.values())}) turn "
             + ", ".join(f"{t} {turns[t]}" for t in E.TURNS) + ".", "",
             f"The {min(TOP_PAIRS, len(moves))} most common pairs by turns and relative approach (the same in every "
             "rotation):", "",
             "| pair | pairs | configurations |", "|---|---:|---:|",
             *[f"| {m} | {c} | {len(where[m])} |" for m, c in moves.most_common(TOP_PAIRS)], "",
             "Failures per base scenario, of its rotations' episodes over the seeds, the most failed first:", "",
             "| base | failures |", "|---|---:|",
             *[f"| {b} | {c} of {rotations[b] * seeds} |" for b, c in sorted(bases.items(), key=lambda x: (-x[1], x[0]))]]
    return lines


def table_lines(data):
    """One row per configuration, one column per seed, the configurations most seeds fail first."""
    failing, runs = failed_by(data), data["runs"]
    order = sorted(data["configurations"], key=lambda c: -len(failing[c["name"]]))      # stable: the 72's order
    return ["| configuration | seeds failing | background behind a learner | " + " | ".join(f"seed {s}" for s in runs)
            + " |", "|---|---:|---|" + "---|" * len(runs),
            *[f"| {c['name']} | {len(failing[c['name']])} | {behind(c)} | "
              + " | ".join(cell(run["outcomes"][c["name"]]) for run in runs.values()) + " |" for c in order]]


def report_lines(data):
    """results/failures.md."""
    return ["# Where the default fails: each of the 72 configurations once, per seed", "",
            "Each seed's `python train.py` run (the default) plays every configuration once, deterministically (evaluate.py's "
            "`--each`). A cell is `ok` (every learner crossed), `T` (a time-out: a learner still on the road after "
            f"{E.MAX_STEPS} decisions) or `C:` and each two vehicles that collided, `x` between them and `;` between "
            "pairs: L a learner, B background, then the vehicle's index in the configuration (0-based: `python "
            "scenarios.py` lists them, results/failures.json holds them), "
            "its approach and its turn.", "", "## Summary", "", *summary_lines(data), "",
            "## Every configuration", "", *table_lines(data)]


# --- the study ------------------------------------------------------------------------------------
def trained_with(out, seed, flags):
    """Whether the finished run in `out` is what `python train.py --seed S --out OUT FLAGS` trains:
    its config.json the same in every setting but those that leave the numbers as they are
    (SAME_NUMBERS); a setting the file lacks (a run of an earlier version) reads as its default. A
    folder of the study's root that holds a run of other settings (the recipe's, say) is not
    tabulated as the default's: train_run would keep it as it is."""
    expected = dataclasses.asdict(parse_args([*flags, "--seed", str(seed), "--out", out])[0])
    defaults = dataclasses.asdict(Config())
    with open(f"{out}/config.json") as f:
        saved = json.load(f)
    return all(saved.get(key, defaults[key]) == value for key, value in expected.items() if key not in SAME_NUMBERS)


def failures(seeds, root, train=True, command="python -m research.failures"):
    """Train (unless train=False) `python train.py`'s default for each seed into <root>/seedS, play each
    configuration once with every finished run (evaluate_run) and write results/failures.md and .json."""
    scenarios, runs = configurations(), {}
    for seed in seeds:
        out = f"{root}/seed{seed}"
        if os.path.isfile(f"{out}/summary.json") and not trained_with(out, seed, TRAIN_FLAGS):
            fail(f"{out} holds a run of other settings than `python train.py {' '.join(TRAIN_FLAGS)}` (its "
                 "config.json): move it away, or give another --root")
        if train:
            X.train_run(("default", seed, out, TRAIN_FLAGS))
        elif not os.path.isfile(f"{out}/summary.json"):
            continue
        records, metrics = evaluate_run(out, scenarios)
        with open(f"{out}/summary.json") as f:
            training = {**json.load(f), "success_last_500": success_rate(read_episodes(f"{out}/episodes.csv"), 500)}
        runs[str(seed)] = {"run": out, "metrics": X.brief(metrics), "training": training, "outcomes": records}
    if not runs:
        fail(f"no finished runs under {root} for seeds {' '.join(map(str, seeds))} (run without --no-train)")
    data = {"command": command, "root": root, "configurations": [S.to_json(s) for s in scenarios], "runs": runs}
    X.write_report("failures", report_lines(data), data)
    return data


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m research.failures")
    parser.add_argument("--seeds", type=number(int, SEEDS), nargs="+", default=[42, 1, 2, 3, 4])
    parser.add_argument("--root", default="runs/failures", help="where the run folders go (<root>/seedS)")
    parser.add_argument("--no-train", action="store_true", help="only evaluate and tabulate the runs that exist")
    args = parser.parse_args(argv)
    if not args.root:
        fail("--root: an empty folder name")
    command = " ".join(["python -m research.failures", *map(shlex.quote, sys.argv[1:] if argv is None else argv)])
    failures(args.seeds, args.root.rstrip("/") or "/", not args.no_train, command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
