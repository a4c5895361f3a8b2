"""The intersection configurations of MAPS (§4.2): the 72, 18 base scenarios x 4 rotations.

A scenario lists five vehicles (approach N/E/S/W, distance in metres back from the intersection
entry, turn, learner or background); a file may hold configurations of more, which env.py drives
whole while the paper's s^M holds N_MAX = 5 of them. The paper hand-designed its 18 scenarios;
they are published in the authors' repository (DRL-Research/RL, README "Status"), where a
constant always-accelerate policy solves all 72, so ours are our own: base scenarios drawn at
random in the paper's ranges and kept when all four rotations need coordination (§4.2.2), by
`python -m tools.generator --bases 18 --seed 72 --out splits/72.json`, then frozen in
BASE_SCENARIOS. Needs only env.py beside it; the generator and the checks that decide what needs
coordination are in tools/ (tools/generator.py's docstring says how).

    python scenarios.py                    # the 72, one a line: name, then each vehicle
    python scenarios.py --json             # the 72 in the JSON shape load_scenarios() reads
    python scenarios.py --scenarios FILE   # FILE read and validated, its configurations alike

A line names the configuration, then each vehicle: approach, distance [m], turn, L (learner) or B
(background). A file that cannot be read or is no valid scenario file is one line on stderr,
`error: ...`, and exit status 2.

JSON shape: [{"name": str, "vehicles": [{"approach": "N|E|S|W", "distance": metres,
"turn": "straight|left|right", "learner": bool}, ...]}, ...]; load_scenarios() ignores other
fields: --json adds base and rotation, and the generator writes one configuration a line with its
draw, its plan (one A/D sequence per learner, then accelerate), joint_successes and chance
(how many of the 1,024^3 joint plans succeed, and that share: a chance floor) and simple_5.
"""
import argparse
import json
import sys
from dataclasses import dataclass

import env as E


@dataclass(frozen=True)
class Vehicle:
    approach: str      # N, E, S or W: the side the vehicle comes from
    distance: float    # [m] from the intersection entry, 0..75 (§4.2.3)
    turn: str          # straight, left or right
    learner: bool      # driven by a Worker (True) or constant-speed background (False)


@dataclass(frozen=True)
class Scenario:
    name: str
    vehicles: tuple
    base: str = ""
    rotation: int = 0  # quarter turns clockwise on the map (N -> E -> S -> W)


def V(approach, distance, turn, learner):
    return Vehicle(approach, float(distance), turn, learner)


L, B = True, False   # learner, background
# The 18 base scenarios: draws of seed 72 whose four rotations need coordination (module
# docstring; splits/72.json holds every rotation with its plan). Each entry: the draw, a joint plan
# that succeeds (one A/D sequence per learner, then accelerate), the chance floor (the share of
# the 1,024^3 joint plans that succeed) and the first simple behaviour that solves it with 5
# learners (-: none); then V(approach, distance from the entry [m], turn, L = learner | B = background).
# The first learner is the one Phase 1 trains (k = 1).
BASE_SCENARIOS = [
    # draw 43: plan ADAAAAAAAA DAAAAAAAAA AAAAAAAAAA, chance 0.270, 5 learners: -
    Scenario("s01", (V("S", 74.8, "right", L), V("N", 26.3, "straight", L), V("S", 28.1, "left", L),
                     V("S", 57.2, "straight", B), V("N", 58.7, "right", B))),
    # draw 45: plan AAAAAAAAAA DAAAAAAAAA ADAAAAAAAA, chance 0.138, 5 learners: -
    Scenario("s02", (V("W", 39.9, "right", L), V("N", 31.3, "straight", L), V("E", 34.2, "left", L),
                     V("S", 60.3, "left", B), V("S", 27.9, "right", B))),
    # draw 49: plan AAAAAAAAAA AADAAAAAAA ADAAAAAAAA, chance 0.046, 5 learners: -
    Scenario("s03", (V("W", 51.8, "left", L), V("E", 45.3, "right", L), V("N", 71.1, "left", L),
                     V("N", 53.2, "straight", B), V("W", 69.9, "left", B))),
    # draw 50: plan AAAAAAAAAA DAADAAAAAA ADAAAAAAAA, chance 0.142, 5 learners: -
    Scenario("s04", (V("N", 72.2, "left", L), V("N", 32.2, "left", L), V("E", 71.2, "straight", L),
                     V("N", 3.5, "right", B), V("S", 32, "right", B))),
    # draw 67: plan AAAAAAAAAA AAAAAAAAAA ADAAAAAAAA, chance 0.321, 5 learners: -
    Scenario("s05", (V("N", 61.9, "straight", L), V("S", 16.1, "straight", L), V("E", 68, "left", L),
                     V("W", 59.8, "left", B), V("W", 41.7, "straight", B))),
    # draw 75: plan AAAAAAAAAA DAAAAAAAAA DDDAAAAAAA, chance 0.069, 5 learners: fixed-yield-45m
    Scenario("s06", (V("E", 53, "straight", L), V("W", 45.3, "left", L), V("S", 46.8, "straight", L),
                     V("E", 31.1, "left", B), V("W", 58, "straight", B))),
    # draw 88: plan DAAAAAAAAA AAAAAAAAAA AAAAAAAAAA, chance 0.152, 5 learners: -
    Scenario("s07", (V("E", 13.5, "right", L), V("W", 5.9, "left", L), V("N", 58.6, "straight", L),
                     V("E", 69.6, "left", B), V("W", 62.8, "right", B))),
    # draw 98: plan AAAAAAAAAA ADAAAAAAAA DAAAAAAAAA, chance 0.216, 5 learners: -
    Scenario("s08", (V("E", 64.7, "straight", L), V("S", 62.8, "left", L), V("E", 32.9, "left", L),
                     V("S", 24.9, "straight", B), V("W", 5.9, "straight", B))),
    # draw 101: plan AAAAAAAAAA DADAAAAAAA AAAAAAAAAA, chance 0.195, 5 learners: -
    Scenario("s09", (V("S", 45.7, "straight", L), V("E", 37.9, "left", L), V("W", 1.1, "left", L),
                     V("E", 61.8, "straight", B), V("W", 25.1, "right", B))),
    # draw 109: plan AAAAAAAAAA DAAAAAAAAA AAAAAAAAAA, chance 0.113, 5 learners: yield-right-35m
    Scenario("s10", (V("W", 38.8, "left", L), V("N", 37, "left", L), V("S", 23.1, "left", L),
                     V("S", 71.9, "right", B), V("E", 30.7, "left", B))),
    # draw 118: plan AAAAAAAAAA DDDAAAAAAA AAAAAAAAAA, chance 0.081, 5 learners: -
    Scenario("s11", (V("E", 30.2, "right", L), V("W", 27.1, "left", L), V("E", 72.4, "right", L),
                     V("S", 17.7, "left", B), V("S", 2.7, "right", B))),
    # draw 126: plan ADADAAAAAA DAAAAAAAAA AAAAAAAAAA, chance 0.107, 5 learners: -
    Scenario("s12", (V("S", 63, "right", L), V("W", 15.7, "straight", L), V("N", 13.8, "left", L),
                     V("S", 42.7, "right", B), V("E", 22.4, "right", B))),
    # draw 133: plan DAAAAAAAAA ADAAAAAAAA AAAAAAAAAA, chance 0.078, 5 learners: -
    Scenario("s13", (V("E", 35.6, "straight", L), V("S", 41.5, "right", L), V("W", 28.3, "straight", L),
                     V("N", 28.8, "straight", B), V("S", 57.6, "right", B))),
    # draw 137: plan ADAAAAAAAA AAAAAAAAAA DAADAAAAAA, chance 0.047, 5 learners: -
    Scenario("s14", (V("W", 65, "straight", L), V("S", 8, "left", L), V("E", 21.8, "left", L),
                     V("N", 15.3, "straight", B), V("E", 42.6, "left", B))),
    # draw 149: plan AAAAAAAAAA AAAAAAAAAA DAAAAAAAAA, chance 0.250, 5 learners: -
    Scenario("s15", (V("N", 52.8, "left", L), V("W", 5.6, "right", L), V("N", 2.3, "straight", L),
                     V("E", 9, "straight", B), V("N", 36.3, "right", B))),
    # draw 178: plan AAAAAAAAAA AAAAAAAAAA ADDAAAAAAA, chance 0.530, 5 learners: -
    Scenario("s16", (V("S", 73, "straight", L), V("N", 25.4, "left", L), V("E", 66.5, "left", L),
                     V("N", 52.9, "straight", B), V("S", 10.2, "left", B))),
    # draw 179: plan DAAAAAAAAA ADAAAAAAAA AAAAAAAAAA, chance 0.055, 5 learners: -
    Scenario("s17", (V("N", 8.9, "left", L), V("N", 31.2, "left", L), V("E", 11.2, "left", L),
                     V("N", 45, "straight", B), V("S", 73.4, "right", B))),
    # draw 213: plan AAAAAAAAAA DAAAAAAAAA AAAAAAAAAA, chance 0.166, 5 learners: -
    Scenario("s18", (V("S", 0.1, "right", L), V("E", 48.6, "left", L), V("S", 55.2, "left", L),
                     V("W", 65.2, "straight", B), V("N", 30.3, "left", B))),
]


def rotate(scenario, k):
    """The scenario turned by k * 90 degrees: each approach moves k places along N -> E -> S -> W.

    In the env frame (x east, y south) every position p becomes R(k * 90 deg) p; turns are kept."""
    shift = {a: E.APPROACHES[(i + k) % 4] for i, a in enumerate(E.APPROACHES)}
    vehicles = tuple(Vehicle(shift[v.approach], v.distance, v.turn, v.learner)
                     for v in scenario.vehicles)
    base = scenario.base or scenario.name
    rotation = (scenario.rotation + k) % 4
    return Scenario(f"{base}-r{90 * rotation}", vehicles, base, rotation)


def configurations(bases=None):
    """The 72 configurations: every base scenario at 0, 90, 180 and 270 degrees (§4.2.1)."""
    return [rotate(b, k) for b in (BASE_SCENARIOS if bases is None else bases) for k in range(4)]


# --- reading and writing scenario files -----------------------------------------------------------
class ScenarioError(ValueError):
    pass


def validate(scenario):
    """Raise ScenarioError naming the scenario and field for anything the env cannot place."""
    where = f"scenario {scenario.name!r}"
    if not scenario.vehicles:     # more than N_MAX is allowed: the env drives all, s^M holds N_MAX
        raise ScenarioError(f"{where}: needs at least one vehicle")
    for i, v in enumerate(scenario.vehicles):
        if v.approach not in E.APPROACHES:
            raise ScenarioError(f"{where}, vehicle {i}: approach must be one of N, E, S, W, got {v.approach!r}")
        if v.turn not in E.TURNS:
            raise ScenarioError(f"{where}, vehicle {i}: turn must be straight, left or right, got {v.turn!r}")
        if not 0 <= v.distance <= E.MAX_DISTANCE:
            raise ScenarioError(f"{where}, vehicle {i}: distance must be in 0..{E.MAX_DISTANCE:g} m, got {v.distance}")
    for a in E.APPROACHES:
        d = sorted(v.distance for v in scenario.vehicles if v.approach == a)
        if any(far - near < 10 for near, far in zip(d, d[1:])):
            raise ScenarioError(f"{where}: vehicles on approach {a} closer than 10 m to each other")
    return scenario


def load_scenarios(path):
    """Read scenarios from a JSON file (shape in the module docstring); errors name the field."""
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ScenarioError(f"{path}: cannot read scenarios: {e}") from None
    if not isinstance(data, list) or not data:
        raise ScenarioError(f"{path}: expected a non-empty JSON list of scenarios")
    scenarios = []
    for n, item in enumerate(data):
        name = item.get("name", f"#{n}") if isinstance(item, dict) else f"#{n}"
        vehicles = item.get("vehicles") if isinstance(item, dict) else None
        if not isinstance(vehicles, list):
            raise ScenarioError(f"{path}: scenario {name!r}: 'vehicles' must be a list")
        parsed = []
        for i, v in enumerate(vehicles):
            for field, kind in (("approach", str), ("distance", (int, float)), ("turn", str), ("learner", bool)):
                if not isinstance(v, dict) or not isinstance(v.get(field), kind) or (
                        field == "distance" and isinstance(v.get(field), bool)):
                    raise ScenarioError(f"{path}: scenario {name!r}, vehicle {i}: field {field!r} missing or not {kind}")
            parsed.append(V(v["approach"], v["distance"], v["turn"], v["learner"]))
        scenarios.append(validate(Scenario(str(name), tuple(parsed))))
    return scenarios


def to_json(scenario, **extra):
    return {"name": scenario.name,
            "vehicles": [{"approach": v.approach, "distance": v.distance, "turn": v.turn,
                          "learner": v.learner} for v in scenario.vehicles], **extra}


def describe(scenario):
    """One line: the name, then each vehicle's approach, distance [m], turn and L or B."""
    return f"{scenario.name:12}" + "".join(f"  {v.approach} {v.distance:>4} {v.turn:8} {'L' if v.learner else 'B'}"
                                           for v in scenario.vehicles)


class Parser(argparse.ArgumentParser):
    def error(self, message):          # one line, no usage block (-h shows the usage)
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)


def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], allow_abbrev=False)
    parser.add_argument("--json", action="store_true", help="print the configurations as JSON (the shape above)")
    parser.add_argument("--scenarios", metavar="FILE", help="read and validate FILE instead of the 72")
    args = parser.parse_args(argv)
    if args.scenarios:
        try:
            scenarios = load_scenarios(args.scenarios)
        except ScenarioError as e:
            parser.error(str(e))
        except UnicodeDecodeError:
            parser.error(f"{args.scenarios}: cannot read scenarios: not UTF-8 text")
        entries = [to_json(s) for s in scenarios]
    else:
        scenarios = configurations()
        entries = [to_json(s, base=s.base, rotation=90 * s.rotation) for s in scenarios]
    print(json.dumps(entries, indent=1) if args.json else "\n".join(describe(s) for s in scenarios))
    return 0


if __name__ == "__main__":
    sys.exit(main())
