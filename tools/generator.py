"""The configuration generator and the filter table (§4.2.2; ours): what made the 72 and the splits.

Draws configurations at random in the paper's ranges and keeps those that need coordination, and
re-checks a set of configurations against every filter. The 72 themselves are frozen in
scenarios.py, which needs none of this.

    python -m tools.generator                    # the filter table of the 72; exit 1 if one fails a filter
    python -m tools.generator --scenarios FILE   # the same for the configurations of FILE
    python -m tools.generator --bases 18 --seed 72 --out splits/72.json       # the 72's base scenarios
    python -m tools.generator --generate 200 --seed 1000 --out splits/test.json   # the test split
    python -m tools.generator --generate 1000 --seed 2000 --all-classes --out splits/fresh.json
                                                 # the fresh set: every draw, labelled by what it takes
    python -m tools.generator --generate 100 --seed 3000 --vehicles 6-8 --out splits/crowded.json
                                                 # 6 to 8 vehicles (3 learners), beyond the paper's N_max

Needs coordination (§4.2.2, decided by tools/coordination.py with 3 learners): solvable, some
joint plan of per-learner action sequences gets every learner across with no collision, and no
simple behaviour solves it: every learner taking the same plan (1,024 of them), keep-speed, fixed
yielding and priority to the right at 5-50 m (coordination's docstring lists them and says why
these). With 5 learners (the zero-shot test) the simple behaviours are checked too and the first
that succeeds is recorded (simple_5); --five-learners makes that a filter.

The filters, in the order the generator applies them (rejection()):
  gap         two vehicles on one approach less than 10 m apart (scenarios.validate: they would overlap);
  background  background vehicles collide when they drive alone;
  simple      a simple behaviour succeeds (counted one by one in the counts file);
  unsolvable  no joint plan succeeds.
The joint plan found is replayed in env.IntersectionEnv, and must succeed there. The filter
table also shows how the rule-based reference policy (tools/rule.py) does on each.

Generated configurations (`--generate N --seed S [--out FILE]`). Draw d of seed S comes from
np.random.default_rng([S, d]): five vehicles, each with an approach uniform over N, E, S, W, a
turn uniform over straight, left, right and a distance uniform on 0.0, 0.1, ..., 75.0 m
(§4.2.3); the first 3 are learners, the rest constant-speed background (`--vehicles 6-8`: first
a count uniform on 6..8, then that many vehicles; splits/crowded.json, for the set Master of
research/set_master.py, which has no N_max cap). Draws d = 0, 1, 2, ...
are kept in order while they pass every filter; `--bases N` keeps a draw when all four of its
rotations do (named s01, s02, ...). Same seed, same file, byte for byte; the first m
configurations of N are those of --generate m. Beside --out FILE the rejection counts go to
FILE.counts.json (FILE less .json). With --all-classes only the gap and background filters
reject: every other draw is kept with its "class", coordination (it needs coordination; its
plan as above), simple (with the behaviour that solves it, "solved_by") or unsolvable. That is
the distribution `--scenarios fresh` trains on (research/train.py), sorted by what each takes.

What is written: scenarios.py's JSON shape, one configuration a line, and per configuration: base
and rotation (--bases), its draw, its plan (one A/D sequence per learner, then accelerate),
joint_successes and chance (how many of the 1,024^3 joint plans succeed, and that share: a chance
floor) and simple_5.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

import env as E
import vector_env as VE
from scenarios import Scenario, ScenarioError, V, Vehicle, configurations, load_scenarios, rotate, to_json, validate
from tools import coordination as C
from tools import rule as R
from train import SEEDS, Parser, entry_point, fail, number

CLASSES = ("coordination", "simple", "unsolvable")  # --all-classes: what a draw past the cheap filters is


def by_class(path):
    """{class: its configurations, in file order} of a file that `--generate N --all-classes`
    wrote (CLASSES: coordination, simple, unsolvable); ScenarioError if one has no class."""
    scenarios = load_scenarios(path)
    with open(path) as f:
        labels = [entry.get("class") for entry in json.load(f)]
    unknown = [s.name for s, label in zip(scenarios, labels) if label not in CLASSES]
    if unknown:
        raise ScenarioError(f"{path}: scenario {unknown[0]!r} has no class (write the file with --all-classes)")
    return {c: [s for s, label in zip(scenarios, labels) if label == c] for c in CLASSES}


def background_collides(scenarios):
    """For each scenario: two of its background vehicles collide when they drive alone (each holds
    20 m/s to its exit; vector_env.pair_crash, highway-env's collision rule). All in one batch."""
    if not scenarios:
        return []
    starts = [VE.initial_state(s, 3) for s in scenarios]
    background = [np.flatnonzero(~start["learner"]) for start in starts]
    rows = np.cumsum([0] + [len(b) for b in background])
    tracks = VE.drive_alone({key: np.concatenate([start[key][b] for start, b in zip(starts, background)])
                             for key in starts[0]}, np.full((rows[-1], E.MAX_STEPS), -1))
    pairs = [(rows[n] + u, rows[n] + w) for n, b in enumerate(background) for u, w in zip(*np.triu_indices(len(b), 1))]
    first, second = (np.array([p[i] for p in pairs], int) for i in (0, 1))
    crash = np.isfinite(VE.pair_crash(tracks.take(first), tracks.take(second))) if pairs else np.zeros(0, bool)
    owner = np.searchsorted(rows, first, side="right") - 1
    return [bool(crash[owner == n].any()) for n in range(len(scenarios))]


# --- the filters (§4.2.2) -------------------------------------------------------------------------
FILTERS = ("gap", "background", "simple", "unsolvable")   # in the order rejection() applies them


def rejection(scenario, reactive=False, cheap=None):
    """The first filter `scenario` fails with 3 learners (FILTERS; the module docstring), what
    failed it (the simple behaviour that solves it, else None), and coordination.examine's record
    (None for gap and background). reactive: examine's; cheap: cheap_rejections' answer when known.
    A plan that the search predicts but that fails when replayed in the env is a bug of the
    prediction: RuntimeError."""
    failed = cheap_rejections([scenario])[0] if cheap is None else cheap
    if failed:
        return failed, None, None
    found = C.examine(scenario, 3, reactive=reactive)
    if found.simple:
        return "simple", found.simple, found
    if found.plan is None:
        return "unsolvable", None, found
    if not found.replayed:
        raise RuntimeError(f"{scenario.name}: the joint plan {found.plan} was predicted to succeed and fails in the env")
    return None, None, found


def cheap_rejections(scenarios):
    """For each scenario 'gap': two vehicles on one approach closer than 10 m (validate);
    'background': the background vehicles collide alone; else '' (the cheap filters pass)."""
    def gap(scenario):
        try:
            validate(scenario)
        except ScenarioError:
            return True
        return False
    gaps = [gap(s) for s in scenarios]
    collides = iter(background_collides([s for s, g in zip(scenarios, gaps) if not g]))
    return ["gap" if g else ("background" if next(collides) else "") for g in gaps]


def record(scenario, found, simple_5, **extra):
    """The JSON entry of an accepted configuration: to_json's, the extra fields, its plan, how
    many of the 2^30 joint plans succeed (and that share, the chance floor) and the first simple
    behaviour that solves it with 5 learners (None: none)."""
    return to_json(scenario, **extra, plan=list(found.plan), joint_successes=found.successes,
                   chance=float(f"{found.chance():.4g}"), simple_5=simple_5)


def draw(seed, index, n_learners=3, vehicles=(5, 5)):
    """Draw `index` of stream `seed`, from its own generator (so any draw is cheap to redo): five
    vehicles (vehicles=(lo, hi): a count uniform on lo..hi, drawn first when lo < hi), each with
    an approach and a turn uniform over their values and a distance uniform on 0.0, 0.1, ...,
    75.0 m; the first n_learners learn, the rest are background."""
    rng = np.random.default_rng([seed, index])
    count = int(rng.integers(vehicles[0], vehicles[1] + 1)) if vehicles[0] < vehicles[1] else vehicles[0]
    vehicles = tuple(V(str(rng.choice(E.APPROACHES)), int(rng.integers(0, 10 * E.MAX_DISTANCE + 1)) / 10,
                       str(rng.choice(E.TURNS)), n < n_learners) for n in range(count))
    return Scenario(f"g{seed}-{index:06d}", vehicles)


BLOCK = 16      # draws whose reactive behaviours the generator plays in one batch


def generate(count, seed, rotations=False, five=False, progress=None, all_classes=False, vehicles=(5, 5)):
    """The first `count` draws of stream `seed` that need coordination (module docstring).

    rotations: each draw is a base scenario, kept when all four of its rotations pass, and named
    s01, s02, ... (the 72: count 18); five: also rejected when a simple behaviour solves it with 5
    learners; all_classes: every draw past the cheap filters is kept, its "class" (CLASSES) in its
    entry and, for a simple one, the behaviour that solves it ("solved_by"): the distribution
    `--scenarios fresh` trains on (research/train.py), sorted by what it takes; vehicles: draw's.
    Returns (kept,
    rejected, draws): JSON entries (record), the rejections (every
    filter's count, and the simple behaviours' one by one), the draws made; progress(entries,
    rejected, draws) is called with each draw kept. Draws are taken in order, so the first m of
    `generate(n, seed)` are `generate(m, seed)`."""
    kept, index, block = [], 0, []
    rejected = {"gap": 0, "background": 0, "simple": 0, "unsolvable": 0, "simple with 5 learners": 0, "by behaviour": {}}
    while len(kept) < count * (4 if rotations else 1):
        if not block:       # the next BLOCK draws; their reactive behaviours played in one batch
            drawn = [draw(seed, i, 3, vehicles) for i in range(index, index + BLOCK)]
            cheap = cheap_rejections(drawn)
            answers = iter(C.first_reactive([d for d, failed in zip(drawn, cheap) if not failed], 3))
            block = [(failed, None if failed else next(answers)) for failed in cheap]
        cheap, reactive = block.pop(0)
        drawn = draw(seed, index, 3, vehicles)
        if rotations:
            drawn = Scenario(f"s{len(kept) // 4 + 1:02d}", drawn.vehicles)
        entries = []
        for k in range(4) if rotations else [None]:
            scenario = drawn if k is None else rotate(drawn, k)
            failed, behaviour, found = rejection(scenario, reactive, cheap) if k in (None, 0) else rejection(scenario)
            if failed is None:
                simple_5 = C.examine(scenario, 5, known=found).simple
                if five and simple_5:
                    failed, behaviour = "simple with 5 learners", simple_5
            if failed:
                rejected[failed] += 1
                if behaviour:
                    family = "common plan" if behaviour.startswith("common-") else behaviour
                    rejected["by behaviour"][family] = rejected["by behaviour"].get(family, 0) + 1
                if not (all_classes and failed in CLASSES):
                    break
                entries.append(to_json(scenario, draw=index, **{"class": failed, "solved_by": behaviour}))
                continue
            extra = dict(draw=index) if k is None else dict(base=drawn.name, rotation=90 * k, draw=index)
            if all_classes:
                extra["class"] = "coordination"
            entries.append(record(scenario, found, simple_5, **extra))
        else:
            kept += entries
            if progress:
                progress(entries, rejected, index + 1)
        index += 1
    rejected["by behaviour"] = dict(sorted(rejected["by behaviour"].items()))
    return kept, rejected, index


def write_generated(args):
    """--generate / --bases: draw, filter, write the JSON (stdout without --out) one configuration a
    line as each is kept (so a run stopped after m holds those of --generate m but the closing
    bracket), a progress line on stderr for each, and, beside an --out FILE, FILE's rejection
    counts (FILE with .counts.json)."""
    start = time.perf_counter()
    count = args.bases if args.bases is not None else args.generate
    out = open(args.out, "w") if args.out else sys.stdout
    written = []

    def progress(entries, rejected, draws):
        for entry in entries:
            out.write(("[\n" if not written else ",\n") + json.dumps(entry))
            written.append(entry)
        out.flush()
        print(f"kept {len(written)} of {draws} draws: {json.dumps(rejected)}", file=sys.stderr, flush=True)

    kept, rejected, draws = generate(count, args.seed, rotations=args.bases is not None, five=args.five_learners,
                                     progress=progress, all_classes=args.all_classes, vehicles=args.vehicles)
    out.write("\n]\n")
    counts = {"command": " ".join(["python -m tools.generator"] + sys.argv[1:]), "kept": len(kept), "draws": draws,
              "rejected": rejected}
    if args.all_classes:     # only the cheap filters reject; the rest is sorted into CLASSES
        counts["rejected"] = {name: rejected[name] for name in ("gap", "background")}
        counts["classes"] = {"coordination": len(kept) - rejected["simple"] - rejected["unsolvable"],
                             **{name: rejected[name] for name in ("simple", "unsolvable", "by behaviour")}}
    if args.out:
        out.close()
        with open(counts_path(args.out), "w") as f:
            json.dump(counts, f, indent=1)
            f.write("\n")
    seconds = time.perf_counter() - start
    print(f"kept {len(kept)} of {draws} draws (seed {args.seed}) in {seconds:.0f} s; rejected: "
          + ", ".join(f"{n} {name}" for name, n in counts["rejected"].items() if name != "by behaviour")
          + ("; kept: " + ", ".join(f"{counts['classes'][name]} {name}" for name in CLASSES) if args.all_classes else ""),
          file=sys.stderr)


def counts_path(path):
    """Where the rejection counts of a generated FILE go: FILE with .counts.json for .json."""
    return (path[:-len(".json")] if path.endswith(".json") else path) + ".counts.json"


def check_out(path):
    """--generate's --out FILE can be written: checked before the first draw."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path) or not os.path.isdir(folder) or not os.access(folder, os.W_OK):
        fail(f"--out {path}: cannot write there")


# --- canonical forms: one configuration under another name ---------------------------------------
MIRROR = {"N": "N", "S": "S", "E": "W", "W": "E"}             # the map reflected about its N-S axis
MIRROR_TURN = {"straight": "straight", "left": "right", "right": "left"}


def canonical(scenario):
    """One key for a configuration and every copy of it: any rotation, the mirror image (east and
    west swap, so do left and right turns) and any order of the vehicles of one role. Two
    scenarios are the same configuration when their keys are equal."""
    forms = []
    for mirrored in (False, True):
        vehicles = scenario.vehicles if not mirrored else tuple(
            Vehicle(MIRROR[v.approach], v.distance, MIRROR_TURN[v.turn], v.learner) for v in scenario.vehicles)
        for k in range(4):
            turned = rotate(Scenario("", vehicles), k).vehicles
            forms.append(tuple(tuple(sorted((v.approach, v.distance, v.turn) for v in turned if v.learner == role))
                               for role in (True, False)))
    return min(forms)


def shared_configurations(scenarios, others):
    """How many of `scenarios` are (canonical) configurations of `others`."""
    keys = {canonical(s) for s in others}
    return sum(canonical(s) in keys for s in scenarios)


# --- the check table ------------------------------------------------------------------------------
def check(scenario):
    """Every filter on one configuration: a row of the filter table."""
    failed, behaviour, found = rejection(scenario)
    row = {"name": scenario.name, "rejected": failed, "simple": behaviour,
           "plan": None if found is None or found.plan is None else list(found.plan),
           "chance": None if found is None or found.successes is None else found.chance(),
           "replayed": None if found is None else found.replayed}
    row["simple_5"] = C.examine(scenario, 5, known=found).simple if failed is None else None
    row["rule"] = R.outcome(C.run_episode(E.IntersectionEnv([scenario], 3), R.rule_policy, scenario)) if failed != "gap" else None
    return row


def print_table(rows):
    """One row per configuration: the filter that rejects it (none: it needs coordination), the
    simple behaviour that solves it, the chance floor, whether the plan replayed, the 5-learner
    check, the rule policy's outcome (3 learners) and the plan; then the counts."""
    print(f"{'configuration':15} {'rejected by':>11} {'simple behaviour (k=3)':>24} {'chance':>8} "
          f"{'replayed':>8} {'simple behaviour (k=5)':>24} {'rule':>9}  plan")
    for r in rows:
        chance = "-" if r["chance"] is None else f"{r['chance']:.4f}"
        print(f"{r['name']:15} {r['rejected'] or '-':>11} {r['simple'] or '-':>24} {chance:>8} "
              f"{str(r['replayed'] if r['replayed'] is not None else '-'):>8} {r['simple_5'] or '-':>24} "
              f"{r['rule'] or '-':>9}  " + " ".join(r["plan"] or ["-"]))
    chances = [r["chance"] for r in rows if r["rejected"] is None]
    print(f"need coordination (k=3): {sum(r['rejected'] is None for r in rows)}/{len(rows)}; rejected: "
          + ", ".join(f"{sum(r['rejected'] == f for r in rows)} {f}" for f in FILTERS)
          + f"; also with 5 learners: {sum(r['rejected'] is None and not r['simple_5'] for r in rows)}/{len(rows)}"
          + f"; the rule policy succeeds on {sum(r['rule'] == 'success' for r in rows)}/{len(rows)}"
          + (f"; chance floor median {np.median(chances):.4f}, range {min(chances):.4f}-{max(chances):.4f}" if chances else ""))


def vehicle_range(text):
    """--vehicles: "N" or "LO-HI", 3 <= LO <= HI (the check needs 3 learners) -> (LO, HI)."""
    try:
        lo, hi = (int(part) for part in (text.split("-") if "-" in text else (text, text)))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or LO-HI, got {text!r}") from None
    if not 3 <= lo <= hi:
        raise argparse.ArgumentTypeError(f"expected 3 <= LO <= HI, got {text!r}")
    return lo, hi


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m tools.generator")
    parser.add_argument("--scenarios", metavar="FILE", help="check the configurations of FILE instead of the 72")
    parser.add_argument("--generate", type=number(int, "[1, inf)"), metavar="N",
                        help="draw configurations until N need coordination")
    parser.add_argument("--bases", type=number(int, "[1, inf)"), metavar="N",
                        help="draw base scenarios until N have four rotations that need coordination (the 72: 18)")
    parser.add_argument("--seed", type=number(int, SEEDS), default=0, help="seed of --generate and --bases")
    parser.add_argument("--five-learners", action="store_true",
                        help="--generate/--bases: also reject what a simple behaviour solves with 5 learners")
    parser.add_argument("--all-classes", action="store_true",
                        help="--generate: keep every draw past the gap and background filters, each labelled "
                        "coordination, simple (with the behaviour that solves it) or unsolvable: the distribution "
                        "that `--scenarios fresh` trains on (splits/fresh.json)")
    parser.add_argument("--vehicles", type=vehicle_range, default=(5, 5), metavar="N|LO-HI",
                        help="--generate: vehicles per configuration, N or a count drawn uniformly from LO..HI "
                        "(default 5, the paper's; the first 3 learn)")
    parser.add_argument("--out", metavar="FILE", help="where --generate/--bases write their JSON (default: stdout)")
    args = parser.parse_args(argv)
    if args.generate is not None and args.bases is not None:
        fail("--generate and --bases: give one")
    if args.vehicles != (5, 5) and args.generate is None:
        fail("--vehicles: give it with --generate (the 72's base scenarios have five)")
    if args.all_classes and (args.generate is None or args.five_learners):
        fail("--all-classes: give it with --generate, without --five-learners")
    if args.generate is not None or args.bases is not None:
        if args.out:
            check_out(args.out)
        write_generated(args)
        return 0
    if args.scenarios:
        try:
            scenarios = load_scenarios(args.scenarios)
        except ScenarioError as e:
            fail(str(e))
        few = [s.name for s in scenarios if len(s.vehicles) < 3]
        if few:
            fail(f"--scenarios {args.scenarios}: scenario {few[0]!r} has fewer than 3 vehicles (the check needs 3 learners)")
    else:
        scenarios = configurations()
    rows = [check(s) for s in scenarios]
    print_table(rows)
    bad = [r["name"] for r in rows if r["rejected"] or not r["replayed"]]
    if bad:
        print("do not need coordination: " + ", ".join(bad), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
