"""The intersection configurations of MAPS (§4.2): the paper's 72 (18 base scenarios x 4
rotations) and configurations drawn at random in the paper's ranges (issue 10). Needs env.py and
planner.py beside it.

A scenario lists five vehicles (approach N/E/S/W, distance in metres back from the intersection
entry, turn, learner or background). The paper hand-designed its 18 scenarios; they are published
in the authors' repository (DRL-Research/RL, README "Status"), where a constant always-accelerate
policy solves all 72, so ours are our own: drawn at random (`python scenarios.py --search 18
--seed 0`) and kept only where the checks below held under the rule of that time (solvable by the
rule policy, the old non-triviality), then frozen in the table with the conflict each poses.

    python scenarios.py          # one row per configuration; exit 1 if any is unsolvable or trivial
    python scenarios.py --json   # the 72 configurations in the JSON shape load_scenarios() reads
    python scenarios.py --generate 200 --seed 1000 --out splits/test.json   # the test split

Checks (§4.2.2), run on every configuration, with 3 learners (the main setting), 1 (Phase 1) and
5 (the zero-shot test):
- solvable: some joint plan gets every learner across with no collision within 50 steps. The
  rule-based reference policy (rule_policy) finding one is enough; the search (solve()) decides
  without it: every combination of per-learner open-loop plans "decelerate n times, then
  accelerate" (n = 0..8, 9^k combinations, predicted by planner.search and played in the env),
  then the receding-horizon planner of planner.py;
- non-trivial, as the 72 were frozen (the exit status): learners that only keep their speed
  (alternating accelerate/decelerate) collide, and learners that only accelerate collide or fail,
  with 3 learners and (our addition, so that Phase 1 is no "always accelerate" task either) with 1;
- non-trivial, the generator's rule (reported in the table, not enforced on the 72): keep-speed,
  always-accelerate and fixed-yield (§4.2.2's "simple reactive behaviors such as fixed yielding")
  all fail;
- background vehicles alone do not collide (reported; enforced by the generator).

Generated configurations (`--generate N --seed S [--learners K] [--out FILE]`, ours). Draw d of
seed S comes from np.random.default_rng([S, d]): five vehicles, each with an approach uniform over
N, E, S, W, a turn uniform over straight, left, right and a distance uniform on 0.0, 0.1, ..., 75.0 m
(§4.2.3); the first K (default 3) are learners, the rest constant-speed background. Draws d = 0,
1, 2, ... are kept in order while they pass, for k = K learners, the filters in this order:
  gap         two vehicles on one approach less than 10 m apart (validate(): they would overlap);
  background  background vehicles collide when they drive alone;
  trivial     keep-speed, always-accelerate or fixed-yield succeeds;
  unsolvable  the search finds no joint plan.
Same seed, same file, byte for byte; the first m configurations of N are those of --generate m.
Each entry also records its draw index and what solved it ("open-loop" or "planner").

JSON shape: [{"name": str, "vehicles": [{"approach": "N|E|S|W", "distance": metres,
"turn": "straight|left|right", "learner": bool}, ...]}, ...]; --generate writes one configuration
a line.
"""
import json
import os
import sys
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

import env as E
import planner as P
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
# Each entry: the conflict it poses (what "always accelerate" runs into), then the scenario:
# V(approach, distance from the entry [m], turn, L = learner | B = background). The first learner
# is the one Phase 1 trains (k = 1); "must yield" means the rule policy lets the other go first.
BASE_SCENARIOS = [
    # First learner must yield to E-left (paths cross)
    Scenario("s01", (V("S", 20, "straight", L), V("N", 60, "straight", L), V("S", 70, "right", L),
                     V("E", 5, "left", B), V("W", 45, "straight", B))),
    # First learner must yield to E-straight (paths cross);
    # accelerating learners also meet each other (S-straight, N-right)
    Scenario("s02", (V("S", 25, "straight", L), V("E", 65, "right", L), V("N", 40, "right", L),
                     V("E", 20, "straight", B), V("N", 70, "straight", B))),
    # First learner must yield to N-straight (paths cross)
    Scenario("s03", (V("S", 75, "left", L), V("N", 20, "left", L), V("S", 0, "left", L),
                     V("N", 50, "right", B), V("N", 60, "straight", B))),
    # First learner must yield to S-right (rear-end on the same approach)
    Scenario("s04", (V("S", 65, "right", L), V("W", 65, "right", L), V("E", 70, "left", L),
                     V("W", 5, "straight", B), V("S", 55, "right", B))),
    # First learner must yield to E-right (paths cross)
    Scenario("s05", (V("W", 25, "left", L), V("S", 65, "left", L), V("N", 40, "left", L),
                     V("E", 60, "right", B), V("E", 20, "right", B))),
    # First learner must yield to W-left (paths cross);
    # accelerating learners also meet each other (N-straight, W-right)
    Scenario("s06", (V("N", 20, "straight", L), V("S", 75, "left", L), V("W", 35, "right", L),
                     V("S", 60, "straight", B), V("W", 10, "left", B))),
    # First learner must yield to E-left (paths cross)
    Scenario("s07", (V("W", 65, "right", L), V("W", 40, "straight", L), V("N", 70, "left", L),
                     V("W", 25, "left", B), V("E", 45, "left", B))),
    # First learner must yield to W-straight (paths cross);
    # accelerating learners also meet each other (S-left, W-right)
    Scenario("s08", (V("S", 45, "left", L), V("W", 30, "right", L), V("S", 5, "straight", L),
                     V("E", 40, "right", B), V("W", 40, "straight", B))),
    # First learner must yield to E-straight (paths cross);
    # accelerating learners also meet each other (N-straight, E-left)
    Scenario("s09", (V("N", 35, "straight", L), V("S", 55, "left", L), V("E", 40, "left", L),
                     V("S", 15, "left", B), V("E", 20, "straight", B))),
    # First learner must yield to W-left (paths cross)
    Scenario("s10", (V("S", 65, "left", L), V("N", 55, "left", L), V("E", 70, "left", L),
                     V("W", 30, "right", B), V("W", 55, "left", B))),
    # First learner must yield to W-left (paths cross);
    # accelerating learners also meet each other (E-straight, W-straight, N-right)
    Scenario("s11", (V("E", 45, "straight", L), V("W", 70, "straight", L), V("N", 50, "right", L),
                     V("W", 40, "left", B), V("E", 5, "right", B))),
    # First learner must yield to N-straight (rear-end on the same approach)
    Scenario("s12", (V("N", 50, "straight", L), V("E", 55, "straight", L), V("E", 75, "left", L),
                     V("N", 40, "straight", B), V("W", 55, "left", B))),
    # First learner must yield to E-straight (paths cross)
    Scenario("s13", (V("N", 50, "left", L), V("S", 0, "right", L), V("N", 30, "right", L),
                     V("E", 30, "left", B), V("E", 40, "straight", B))),
    # First learner must yield to W-left (paths cross)
    Scenario("s14", (V("N", 75, "straight", L), V("N", 45, "straight", L), V("E", 0, "straight", L),
                     V("S", 50, "straight", B), V("W", 60, "left", B))),
    # First learner must yield to W-left (paths cross);
    # accelerating learners also meet each other (N-straight, S-left, W-right)
    Scenario("s15", (V("N", 65, "straight", L), V("S", 60, "left", L), V("W", 65, "right", L),
                     V("W", 30, "left", B), V("W", 50, "left", B))),
    # First learner must yield to E-straight (rear-end on the same approach)
    Scenario("s16", (V("E", 75, "straight", L), V("W", 70, "straight", L), V("W", 25, "left", L),
                     V("E", 60, "straight", B), V("S", 35, "left", B))),
    # First learner must yield to S-left (paths cross)
    Scenario("s17", (V("N", 60, "right", L), V("S", 70, "right", L), V("S", 10, "straight", L),
                     V("S", 40, "left", B), V("E", 0, "right", B))),
    # First learner must yield to N-left (paths cross)
    Scenario("s18", (V("E", 40, "left", L), V("S", 0, "right", L), V("W", 15, "right", L),
                     V("N", 25, "left", B), V("S", 60, "left", B))),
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


def to_json(scenario, **extra):
    return {"name": scenario.name,
            "vehicles": [{"approach": v.approach, "distance": v.distance, "turn": v.turn,
                          "learner": v.learner} for v in scenario.vehicles], **extra}


# --- prioritized configuration sampling (train.py --prioritized-scenarios; ours, issue 11 lever c) -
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


# --- scripted policies for the non-triviality checks ----------------------------------------------
def keep_speed(obs, env):
    """'Keep speed' without a keep action: accelerate, decelerate, accelerate, ... (all learners)."""
    return np.full(env.n_learners, E.ACCELERATE if env.steps % 2 == 0 else E.DECELERATE)


def always_accelerate(obs, env):
    return np.full(env.n_learners, E.ACCELERATE)


def fixed_yield(obs, env):
    """A reactive rule: decelerate while another vehicle is within 20 m and nearer the centre."""
    actions = np.full(env.n_learners, E.ACCELERATE)
    for i, car in enumerate(env.learners):
        if not car.on_road:
            continue
        r = np.linalg.norm(car.body.position)
        for other in env.cars:
            if other is not car and other.on_road and np.linalg.norm(other.body.position) < r and \
                    np.linalg.norm(other.body.position - car.body.position) < 20:
                actions[i] = E.DECELERATE
    return actions


def run_episode(env, policy, scenario):
    """One episode of `policy(obs, env)` on `scenario`; returns the last info."""
    obs, info = env.reset(options={"scenario": scenario})
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs, env))
        done = terminated or truncated
    return info


def outcome(info):
    return "success" if info["success"] else ("collision" if info["collision"] else "timeout")


# --- the checks of §4.2.2 ------------------------------------------------------------------------
NAIVE = (("keep_speed", keep_speed), ("always_accelerate", always_accelerate), ("fixed_yield", fixed_yield))


def open_loop(decelerations):
    """The joint open-loop plan "learner i decelerates decelerations[i] times, then accelerates"
    as a policy (planner.py's plans, played from the start of an episode)."""
    return lambda obs, env: np.array([P.plan_action(n, env.steps) for n in decelerations])


def solve(env, scenario):
    """Solvable by search (§4.2.2, decided without the rule policy): 'open-loop' when some joint
    plan "decelerate n, then accelerate" (n = 0..8 per learner, all 9^k combinations, predicted by
    planner.search) succeeds when played in the env, else 'planner' when the receding-horizon
    planner (re-planning every decision) succeeds, else None."""
    env.reset(options={"scenario": scenario})
    plan = P.search(env)
    if plan.success and run_episode(env, open_loop(plan.decelerations), scenario)["success"]:
        return "open-loop"
    return "planner" if run_episode(env, P.planner_policy, scenario)["success"] else None


def background_collides(env, scenario):
    """Two background vehicles collide when they drive alone (each holds 20 m/s to its exit)."""
    env.reset(options={"scenario": scenario})
    cars = [c for c in env.cars if not c.learner]
    tracks = [P.drive(c, P.clone(c.body), None, E.MAX_STEPS) for c in cars]
    return any(P.contact_table([tracks[u]], [tracks[w]], cars[u].body, cars[w].body)[0, 0] < np.inf
               for u in range(len(cars)) for w in range(u + 1, len(cars)))


def check(scenarios, n_learners):
    """Outcome of each scripted policy, of the rule policy and of the search, for k learners."""
    env = E.IntersectionEnv(scenarios, n_learners)
    rows = []
    for sc in scenarios:
        row = {"name": sc.name, "base": sc.base or sc.name, "rotation": 90 * sc.rotation}
        for label, policy in (*NAIVE, ("rule", rule_policy)):
            info = run_episode(env, policy, sc)
            row[label] = outcome(info)
            if label == "rule":
                row["rule_travel_time"] = float(info["travel_time"].mean())
        row["search"] = solve(env, sc)
        row["background_collides"] = background_collides(env, sc)
        row["solvable"] = row["rule"] == "success" or row["search"] is not None
        # the rule the 72 were frozen under, and the generator's (module docstring)
        row["trivial"] = row["keep_speed"] != "collision" or row["always_accelerate"] == "success"
        row["trivial_any_naive"] = any(row[label] == "success" for label, _ in NAIVE)
        rows.append(row)
    return rows


def search_bases(seed, count, tries=20000):
    """Draw random base scenarios and keep those whose 4 rotations pass every check under the rule
    the 72 were frozen under (rule policy solvable, old non-triviality): how BASE_SCENARIOS was found."""
    rng = np.random.default_rng(seed)
    kept = []
    for _ in range(tries):
        if len(kept) == count:
            break
        vehicles = tuple(V(str(rng.choice(E.APPROACHES)), 5 * int(rng.integers(0, 16)),
                           str(rng.choice(E.TURNS)), n < 3) for n in range(5))
        try:
            base = validate(Scenario(f"s{len(kept) + 1:02d}", vehicles))
        except ScenarioError:
            continue
        rows = {k: check(configurations([base]), k) for k in (1, 3, 5)}
        if all(r["rule"] == "success" for rs in rows.values() for r in rs) and all(
                not r["trivial"] for k in (1, 3) for r in rows[k]):
            kept.append(base)
            print(base, flush=True)
    return kept


# --- generated configurations (issue 10) ----------------------------------------------------------
FILTERS = ("gap", "background", "trivial", "unsolvable")   # in the order generate() applies them


def draw(seed, index, n_learners):
    """Draw `index` of stream `seed`, from its own generator (so any draw is cheap to redo): five
    vehicles, each with an approach and a turn uniform over their values and a distance uniform on
    0.0, 0.1, ..., 75.0 m; the first n_learners learn, the rest are background."""
    rng = np.random.default_rng([seed, index])
    vehicles = tuple(V(str(rng.choice(E.APPROACHES)), int(rng.integers(0, 10 * E.MAX_DISTANCE + 1)) / 10,
                       str(rng.choice(E.TURNS)), n < n_learners) for n in range(5))
    return Scenario(f"g{seed}-{index:06d}", vehicles)


def rejection(env, scenario):
    """The first filter a drawn scenario fails (FILTERS) and, if none, how it was solved:
    (None, 'open-loop' | 'planner'). `env` is an IntersectionEnv with the generator's k."""
    try:
        validate(scenario)
    except ScenarioError:
        return "gap", None
    if background_collides(env, scenario):
        return "background", None
    if any(run_episode(env, policy, scenario)["success"] for _, policy in NAIVE):
        return "trivial", None
    solved = solve(env, scenario)
    return ("unsolvable", None) if solved is None else (None, solved)


def generate(count, seed, n_learners=3):
    """The first `count` draws of stream `seed` that pass every filter (module docstring).

    Returns (kept, rejected, draws): JSON entries in to_json's shape with the draw index and how the
    configuration was solved, the number of draws each filter rejected, and the draws made. Draws
    are taken in order, so the first m of `generate(n, seed)` are `generate(m, seed)`."""
    env = E.IntersectionEnv([draw(seed, 0, n_learners)], n_learners)
    kept, rejected, index = [], dict.fromkeys(FILTERS, 0), 0
    while len(kept) < count:
        scenario = draw(seed, index, n_learners)
        failed, solved = rejection(env, scenario)
        if failed:
            rejected[failed] += 1
        else:
            kept.append(to_json(scenario, draw=index, solved_by=solved))
        index += 1
    return kept, rejected, index


def write_generated(args):
    """--generate: draw, filter, write the JSON (stdout without --out), report on stderr."""
    start = time.perf_counter()
    kept, rejected, draws = generate(args.generate, args.seed, args.learners)
    seconds = time.perf_counter() - start
    text = "[\n" + ",\n".join(json.dumps(entry) for entry in kept) + "\n]\n"   # one configuration a line
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    solved = {how: sum(e["solved_by"] == how for e in kept) for how in ("open-loop", "planner")}
    print(f"kept {len(kept)} of {draws} draws (seed {args.seed}, {args.learners} learners) in {seconds:.0f} s: "
          f"{len(kept) / seconds:.2f} configurations/s, {draws / seconds:.1f} draws/s; rejected: "
          + ", ".join(f"{n} {name}" for name, n in rejected.items())
          + f"; solved by open-loop plans {solved['open-loop']}, by the planner only {solved['planner']}",
          file=sys.stderr)


def check_out(path):
    """--generate's --out FILE can be written: checked before the first draw."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path) or not os.path.isdir(folder) or not os.access(folder, os.W_OK):
        fail(f"--out {path}: cannot write there")


# --- the check table ------------------------------------------------------------------------------
def print_table(rows):
    """One row per configuration (k = 3, with the rule policy's outcome for k = 1 and 5), then
    the counts per k: the rule the 72 were frozen under, then the search and the generator's rule."""
    print(f"{'configuration':15} {'rot':>4} {'keep-speed':>10} {'always-acc':>10} {'fixed-yield':>11}"
          f" {'rule':>9} {'ATT':>5} {'search':>9} {'non-trivial':>11} | {'k=1 rule':>9} {'k=5 rule':>9}")
    for r, r1, r5 in zip(rows[3], rows[1], rows[5]):
        print(f"{r['name']:15} {r['rotation']:4d} {r['keep_speed']:>10} {r['always_accelerate']:>10}"
              f" {r['fixed_yield']:>11} {r['rule']:>9} {r['rule_travel_time']:5.1f} {r['search'] or '-':>9}"
              f" {'no' if r['trivial_any_naive'] else 'yes':>11} | {r1['rule']:>9} {r5['rule']:>9}")
    for k, rs in rows.items():
        n = len(rs)
        print(f"k={k}: solvable {sum(r['solvable'] for r in rs)}/{n}, non-trivial "
              f"{sum(not r['trivial'] for r in rs)}/{n}, keep-speed successes "
              f"{sum(r['keep_speed'] == 'success' for r in rs)}, always-accelerate successes "
              f"{sum(r['always_accelerate'] == 'success' for r in rs)}, fixed-yield successes "
              f"{sum(r['fixed_yield'] == 'success' for r in rs)}")
        print(f"     search solves {sum(r['search'] is not None for r in rs)}/{n} (open-loop "
              f"{sum(r['search'] == 'open-loop' for r in rs)}, planner only {sum(r['search'] == 'planner' for r in rs)}),"
              f" rule policy {sum(r['rule'] == 'success' for r in rs)}/{n}; background collides alone in "
              f"{sum(r['background_collides'] for r in rs)}; non-trivial by the generator's rule "
              f"(keep-speed, always-accelerate and fixed-yield all fail) {sum(not r['trivial_any_naive'] for r in rs)}/{n}")


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print the 72 configurations as JSON")
    parser.add_argument("--search", type=number(int, "[1, inf)"), metavar="N",
                        help="draw N new base scenarios (how the 18 were found)")
    parser.add_argument("--generate", type=number(int, "[1, inf)"), metavar="N",
                        help="draw configurations until N pass every filter")
    parser.add_argument("--seed", type=number(int, SEEDS), default=0, help="seed of --search and --generate")
    parser.add_argument("--learners", type=number(int, f"[1, {E.N_MAX}]"), default=3,
                        help="learners of --generate (the rest: background)")
    parser.add_argument("--out", metavar="FILE", help="where --generate writes its JSON (default: stdout)")
    args = parser.parse_args(argv)
    if args.generate is not None:
        if args.out:
            check_out(args.out)
        write_generated(args)
        return 0
    if args.search is not None:
        search_bases(args.seed, args.search)
        return 0
    scenarios = configurations()
    rows = {k: check(scenarios, k) for k in (3, 1, 5)}
    if args.json:
        print(json.dumps([to_json(s, base=r["base"], rotation=r["rotation"], solvable=r["solvable"],
                                  trivial=r["trivial"]) for s, r in zip(scenarios, rows[3])], indent=1))
    else:
        print_table(rows)
    bad = [f"{r['name']} (k={k})" for k, rs in rows.items() for r in rs
           if not r["solvable"] or (r["trivial"] and k != 5)]
    if bad:
        print("unsolvable or trivial: " + ", ".join(bad), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
