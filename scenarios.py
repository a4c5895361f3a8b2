"""The intersection configurations of MAPS (§4.2), all of them ones that need coordination.

The 72 (18 base scenarios x 4 rotations) and configurations drawn at random in the paper's
ranges. Needs env.py, planner.py, coordination.py and vector_env.py beside it.

A scenario lists five vehicles (approach N/E/S/W, distance in metres back from the intersection
entry, turn, learner or background). The paper hand-designed its 18 scenarios; they are published
in the authors' repository (DRL-Research/RL, README "Status"), where a constant always-accelerate
policy solves all 72, so ours are our own: base scenarios drawn at random and kept when all four
rotations need coordination (`python scenarios.py --bases 18 --seed 72 --out splits/72.json`),
then frozen in BASE_SCENARIOS.

    python scenarios.py                    # the filter table of the 72; exit 1 if one fails a filter
    python scenarios.py --scenarios FILE   # the same for the configurations of FILE
    python scenarios.py --json             # the 72 configurations in the JSON shape load_scenarios() reads
    python scenarios.py --generate 200 --seed 1000 --out splits/test.json   # the test split
    python scenarios.py --generate 1000 --seed 2000 --all-classes --out splits/fresh.json
                                           # the fresh set: every draw, labelled by what it takes

Needs coordination (§4.2.2, decided by coordination.py with 3 learners): solvable, some joint plan
of per-learner action sequences gets every learner across with no collision, and no simple
behaviour solves it: every learner taking the same plan (1,024 of them), keep-speed, fixed
yielding and priority to the right at 5-50 m (coordination's docstring lists them and says why
these). With 5 learners (the zero-shot test) the simple behaviours are checked too and the first
that succeeds is recorded (simple_5); --five-learners makes that a filter.

The filters, in the order the generator applies them (rejection()):
  gap         two vehicles on one approach less than 10 m apart (validate(): they would overlap);
  background  background vehicles collide when they drive alone;
  simple      a simple behaviour succeeds (counted one by one in the counts file);
  unsolvable  no joint plan succeeds.
The joint plan found is replayed in env.IntersectionEnv, and must succeed there.

Generated configurations (`--generate N --seed S [--out FILE]`, ours). Draw d of seed S comes
from np.random.default_rng([S, d]): five vehicles, each with an approach uniform over N, E, S, W,
a turn uniform over straight, left, right and a distance uniform on 0.0, 0.1, ..., 75.0 m
(§4.2.3); the first 3 are learners, the rest constant-speed background. Draws d = 0, 1, 2, ... are
kept in order while they pass every filter; `--bases N` keeps a draw when all four of its
rotations do (named s01, s02, ...). Same seed, same file, byte for byte; the first m
configurations of N are those of --generate m. Beside --out FILE the rejection counts go to
FILE.counts.json (FILE less .json). With --all-classes only the gap and background filters
reject: every other draw is kept with its "class", coordination (it needs coordination; its
plan as above), simple (with the behaviour that solves it, "solved_by") or unsolvable. That is
the distribution `--scenarios fresh` trains on (research/train.py), sorted by what each takes.

JSON shape: [{"name": str, "vehicles": [{"approach": "N|E|S|W", "distance": metres,
"turn": "straight|left|right", "learner": bool}, ...]}, ...]; the generator writes one
configuration a line and adds, per configuration: base and rotation (--bases), its draw, its plan
(one A/D sequence per learner, then accelerate), joint_successes and chance (how many of the
1,024^3 joint plans succeed, and that share: a chance floor) and simple_5.
"""
import json
import os
import sys
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

import coordination as C
import env as E
import vector_env as VE
from cli import SEEDS, Parser, entry_point, fail, number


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
    if not 1 <= len(scenario.vehicles) <= E.N_MAX:
        raise ScenarioError(f"{where}: needs 1..{E.N_MAX} vehicles, has {len(scenario.vehicles)}")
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


def to_json(scenario, **extra):
    return {"name": scenario.name,
            "vehicles": [{"approach": v.approach, "distance": v.distance, "turn": v.turn,
                          "learner": v.learner} for v in scenario.vehicles], **extra}


# --- prioritized configuration sampling (train.py --prioritized-scenarios; ours) -----------------
PLR_WINDOW = 5          # a configuration's score: its failure rate over its last 5 episodes (ours)
PLR_TEMPERATURE = 1.0   # beta: h(S_i)^(1/beta) = 1 / rank (ours; PLR's 0.1, tuned for continuous value-loss
                        # scores, puts nearly every draw on the top group of tied failure rates)
PLR_STALENESS = 0.1     # rho, the staleness share of the mix (PLR's value)


class PrioritizedSampler:
    """Prioritized level replay over a run's configurations (Jiang et al. 2021, "Prioritized Level
    Replay", §3), scored by failures instead of PLR's value losses: configurations where recent
    episodes failed are drawn more often.

    S_i, the score of configuration i, is its failure rate over its last PLR_WINDOW episodes (1
    while it has none, so each is tried early). The draw mixes rank prioritization and staleness:

        P(i) = (1 - rho) h_i^(1/beta) / sum_j h_j^(1/beta) + rho (c - C_i) / sum_j (c - C_j),

    h_i = 1 / rank(S_i) (rank 1: the highest score; tied scores share their mean rank, so the draw
    does not depend on the configurations' order), c the episode being drawn for, C_i the episode
    that last played i (0: none). `draw` changes nothing; `record` takes in an episode's outcome
    (train.py calls it in episode order, once a batch is back, for the episodes it keeps).
    """

    def __init__(self, n, window=PLR_WINDOW, temperature=PLR_TEMPERATURE, staleness=PLR_STALENESS):
        self.window, self.temperature, self.staleness = window, temperature, staleness
        self.failures = [[] for _ in range(n)]      # per configuration: 1 failed, 0 succeeded, last `window`
        self.last_played = [0] * n                  # C_i

    def probabilities(self, episode):
        """P(i) for a draw for episode number `episode` (> every C_i). -> (n,)"""
        scores = np.array([np.mean(f) if f else 1.0 for f in self.failures])
        ranks = np.empty(len(scores))
        ranks[np.argsort(-scores, kind="stable")] = np.arange(1, len(scores) + 1)
        for score in np.unique(scores):             # ties share their mean rank
            ranks[scores == score] = ranks[scores == score].mean()
        h = ranks ** (-1.0 / self.temperature)
        stale = episode - np.array(self.last_played, float)
        return (1 - self.staleness) * h / h.sum() + self.staleness * stale / stale.sum()

    def draw(self, rng, episode):
        """The index of the configuration episode `episode` plays, drawn with `rng` (np.random.Generator)."""
        p = self.probabilities(episode)
        return int(rng.choice(len(p), p=p))

    def record(self, index, success, episode):
        """Episode `episode` played configuration `index` and succeeded or not."""
        self.failures[index] = (self.failures[index] + [1 - int(success)])[-self.window:]
        self.last_played[index] = episode

    def state_dict(self):
        return {"failures": [list(f) for f in self.failures], "last_played": list(self.last_played)}

    def load_state_dict(self, state):
        self.failures = [list(f) for f in state["failures"]]
        self.last_played = list(state["last_played"])


# --- the rule-based reference policy --------------------------------------------------------------
D_SAFE = 8.0        # [m] centre-to-centre distance the rule keeps from any vehicle it must yield to
HORIZON = 6.0       # [s] how far ahead it predicts
PATH_STEP = 0.5     # [m] resolution of the route polylines


@lru_cache(maxsize=None)
def route_path(approach, turn):
    """Points every PATH_STEP metres along a route's three lanes, and where it counts as crossed."""
    lanes = [E.intersection_network().get_lane(i) for i in E.route_for(approach, turn)]
    points = [lane.position(s, 0) for lane in lanes for s in np.arange(0, lane.length, PATH_STEP)]
    arrival = lanes[0].length + lanes[1].length + E.ARRIVAL_DISTANCE
    return np.array(points), arrival, [lane.length for lane in lanes]


def progress(car):
    """Arc length [m] travelled along the route."""
    points, _, lengths = route_path(car.approach, car.turn)
    j = [i[:2] for i in E.route_for(car.approach, car.turn)].index(car.body.target_lane_index[:2])
    return sum(lengths[:j]) + car.body.lane.local_coordinates(car.body.position)[0]


def predict(car, targets):
    """Positions (T, 2) every 1/15 s over HORIZON under the target speeds `targets` (one per
    second), integrating the speed controller as highway-env does; NaN once the car has crossed."""
    points, arrival, _ = route_path(car.approach, car.turn)
    s, v, dt = progress(car), car.body.speed, 1.0 / E.SIMULATION_FREQUENCY
    out = np.full((int(HORIZON * E.SIMULATION_FREQUENCY), 2), np.nan)
    for n in range(len(out)):
        s += v * dt
        v += (targets[n // E.SIMULATION_FREQUENCY] - v) * car.body.KP_A * dt
        if s < arrival:
            out[n] = points[min(int(s / PATH_STEP), len(points) - 1)]
    return out


def conflicts(track, others):
    """True where a predicted track comes within D_SAFE of any of the others."""
    for other in others:
        d = np.linalg.norm(track - other, axis=1)
        if np.nanmin(d, initial=np.inf) < D_SAFE:
            return True
    return False


def rule_policy(obs, env):
    """Reference policy with privileged, centralized knowledge (not the paper's method).

    Background vehicles cannot yield, so they go first; learners then take turns by how close they
    are to the intersection entry. A learner accelerates if holding its raised target speed keeps
    D_SAFE from everyone before it over the next HORIZON seconds, else it decelerates (and is
    predicted to keep braking, so that those after it plan around a yielding vehicle)."""
    steps = int(HORIZON)
    plans = [predict(c, [c.body.target_speed] * steps) for c in env.cars if c.on_road and not c.learner]
    entry = lambda c: route_path(c.approach, c.turn)[2][0] - progress(c)
    actions = np.zeros(env.n_learners, int)
    order = sorted((i for i, c in enumerate(env.learners) if c.on_road), key=lambda i: entry(env.learners[i]))
    for i in order:
        car = env.learners[i]
        go = predict(car, [min(car.body.target_speed + E.DELTA_SPEED, E.SPEED_RANGE[1])] * steps)
        if not conflicts(go, plans):
            actions[i], plan = E.ACCELERATE, go
        else:
            brake = [max(car.body.target_speed - E.DELTA_SPEED * (n + 1), E.SPEED_RANGE[0]) for n in range(steps)]
            actions[i], plan = E.DECELERATE, predict(car, brake)
        plans.append(plan)
    return actions


# --- episodes ----------------------------------------------------------------------------------
def always_accelerate(obs, env):
    """Every learner accelerates at every decision (a constant policy)."""
    return np.full(env.n_learners, E.ACCELERATE)


run_episode = C.run_episode


def outcome(info):
    return "success" if info["success"] else ("collision" if info["collision"] else "timeout")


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


def draw(seed, index, n_learners=3):
    """Draw `index` of stream `seed`, from its own generator (so any draw is cheap to redo): five
    vehicles, each with an approach and a turn uniform over their values and a distance uniform on
    0.0, 0.1, ..., 75.0 m; the first n_learners learn, the rest are background."""
    rng = np.random.default_rng([seed, index])
    vehicles = tuple(V(str(rng.choice(E.APPROACHES)), int(rng.integers(0, 10 * E.MAX_DISTANCE + 1)) / 10,
                       str(rng.choice(E.TURNS)), n < n_learners) for n in range(5))
    return Scenario(f"g{seed}-{index:06d}", vehicles)


BLOCK = 16      # draws whose reactive behaviours the generator plays in one batch


def generate(count, seed, rotations=False, five=False, progress=None, all_classes=False):
    """The first `count` draws of stream `seed` that need coordination (module docstring).

    rotations: each draw is a base scenario, kept when all four of its rotations pass, and named
    s01, s02, ... (the 72: count 18); five: also rejected when a simple behaviour solves it with 5
    learners; all_classes: every draw past the cheap filters is kept, its "class" (CLASSES) in its
    entry and, for a simple one, the behaviour that solves it ("solved_by"): the distribution
    `--scenarios fresh` trains on (research/train.py), sorted by what it takes. Returns (kept,
    rejected, draws): JSON entries (record), the rejections (every
    filter's count, and the simple behaviours' one by one), the draws made; progress(entries,
    rejected, draws) is called with each draw kept. Draws are taken in order, so the first m of
    `generate(n, seed)` are `generate(m, seed)`."""
    kept, index, block = [], 0, []
    rejected = {"gap": 0, "background": 0, "simple": 0, "unsolvable": 0, "simple with 5 learners": 0, "by behaviour": {}}
    while len(kept) < count * (4 if rotations else 1):
        if not block:       # the next BLOCK draws; their reactive behaviours played in one batch
            drawn = [draw(seed, i, 3) for i in range(index, index + BLOCK)]
            cheap = cheap_rejections(drawn)
            answers = iter(C.first_reactive([d for d, failed in zip(drawn, cheap) if not failed], 3))
            block = [(failed, None if failed else next(answers)) for failed in cheap]
        cheap, reactive = block.pop(0)
        drawn = draw(seed, index, 3)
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
                                     progress=progress, all_classes=args.all_classes)
    out.write("\n]\n")
    counts = {"command": " ".join(["python scenarios.py"] + sys.argv[1:]), "kept": len(kept), "draws": draws,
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
    row["rule"] = outcome(run_episode(E.IntersectionEnv([scenario], 3), rule_policy, scenario)) if failed != "gap" else None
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


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print the 72 configurations as JSON")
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
    parser.add_argument("--out", metavar="FILE", help="where --generate/--bases write their JSON (default: stdout)")
    args = parser.parse_args(argv)
    if args.generate is not None and args.bases is not None:
        fail("--generate and --bases: give one")
    if args.all_classes and (args.generate is None or args.five_learners):
        fail("--all-classes: give it with --generate, without --five-learners")
    if args.generate is not None or args.bases is not None:
        if args.out:
            check_out(args.out)
        write_generated(args)
        return 0
    if args.json:
        print(json.dumps([to_json(s, base=s.base, rotation=90 * s.rotation) for s in configurations()], indent=1))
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
