"""Configurations that need coordination (MAPS §4.2.2): the simple behaviours, solvability over
per-learner plans, and the check that puts them together. Not the paper's method: the paper asks
that every scenario be solvable and that "simple reactive behaviors such as fixed yielding" not
resolve it; this module decides both. Needs env.py and vector_env.py (the repository root) and
tools/planner.py.

    from tools import coordination as C
    C.simple_behaviours()              # [(name, kind, what)]: every behaviour below, by name
    C.behaviour_policy(name)           # one of them as a policy(obs, env), to play in env.py
    record = C.examine(scenario)       # what solves it: a simple behaviour, a joint plan, neither

Plans. A plan is an action sequence of length SEQUENCE_LENGTH = 10 (A: accelerate, D: decelerate),
then accelerate until the learner has crossed: 2^10 = 1,024 plans per learner, written as a
string such as "DDAAAAAAAA".

The simple behaviours (every learner behaves alike, nobody coordinates):
  common plans        every learner takes the same plan: the 1,024 sequences, which hold
                      always-accelerate, "decelerate n times, then accelerate" and stop-and-go;
  keep-speed          accelerate, decelerate, accelerate, ... for the whole episode (there is no
                      keep action), starting with either (keep-speed-A, keep-speed-D);
  fixed yielding      decelerate while another vehicle nearer the centre is within r of it,
                      r = 5, 10, ..., 50 m (fixed-yield-20m);
  priority to the right   the traffic rule of unsignalized intersections: decelerate while a
                      vehicle coming from the approach on its right, nearer the centre, is within
                      r, r = 5, 10, ..., 50 m (yield-right-20m).
They are what a reader would try first: one plan for all, one reactive rule for all, at every
setting. Per-learner plans are not in the list: choosing a different plan for each learner is the
coordination the configurations ask for.

Solvable: some joint plan (one of the 1,024 plans per learner, 1,024^3 with 3 learners) gets
every learner across with no collision within the 50 decisions. In env.py no vehicle reacts to
another until the first collision (learners track their own target speed, background vehicles
hold 20 m/s), so each vehicle is simulated alone once under each of its plans (solo_tracks) and a
joint plan succeeds exactly when every pair of vehicles does (pair_status): a search over
pairwise compatibility tables, not 1,024^3 rollouts. An impact that highway-env flags at the last
sub-step of a decision is no crash for a vehicle that crosses in that decision (it leaves the
road first); for a background vehicle that does not cross it is none if every learner has crossed
by then (the episode ends), else it is. The plan found is replayed in env.IntersectionEnv.

The chance floor of a configuration: the share of the 1,024^3 joint plans that succeed, a plan
drawn uniformly for each learner (a difficulty measure).
"""
import itertools
from dataclasses import dataclass

import numpy as np

import env as E
import vector_env as VE
from tools import planner as P

SEQUENCE_LENGTH = 10                 # actions of a plan before it accelerates to the end
RADII = tuple(range(5, 55, 5))       # [m] of fixed yielding and of priority to the right
LETTERS = {E.ACCELERATE: "A", E.DECELERATE: "D"}
RIGHT_OF = {"S": "E", "E": "N", "N": "W", "W": "S"}   # the approach on a driver's right


def sequences(length=SEQUENCE_LENGTH):
    """(2^length, length) actions: row q is q in binary, most significant digit first, so that
    row 0 decelerates throughout and the last row accelerates throughout (1 = ACCELERATE)."""
    q = np.arange(2 ** length)[:, None]
    return (q >> np.arange(length - 1, -1, -1)) & 1


def plan_name(actions):
    return "".join(LETTERS[int(a)] for a in actions)


def plan_actions(name):
    return [E.ACCELERATE if c == "A" else E.DECELERATE for c in name]


# --- the simple behaviours as policies ------------------------------------------------------------
def open_loop(plans):
    """The joint plan: learner i takes plans[i] (a string of A and D), then accelerates."""
    actions = [plan_actions(p) for p in plans]
    return lambda obs, env: np.array([a[env.steps] if env.steps < len(a) else E.ACCELERATE for a in actions])


KEEP_A, KEEP_D, YIELD, YIELD_RIGHT = range(4)          # the kinds of reactive behaviour
APPROACH_OF_LANE = np.array([E.APPROACHES.index(a) for a, _ in VE.ROUTES for _ in range(3)])
RIGHT_INDEX = np.array([E.APPROACHES.index(RIGHT_OF[a]) for a in E.APPROACHES])


def reactive_behaviours():
    """The simple behaviours that are not plans, played as episodes: [(name, kind, radius [m])]."""
    return ([("keep-speed-A", KEEP_A, 0.0), ("keep-speed-D", KEEP_D, 0.0)]
            + [(f"fixed-yield-{r}m", YIELD, float(r)) for r in RADII]
            + [(f"yield-right-{r}m", YIELD_RIGHT, float(r)) for r in RADII])


def reactive_actions(kind, radius, steps, x, y, on_road, approach, learner_slots):
    """(B, k) actions of B episodes, row b behaving as reactive behaviour kind[b] with radius[b]:
    keep-speed alternates accelerate and decelerate for the whole episode (there is no keep
    action), starting with accelerate (KEEP_A) or decelerate (KEEP_D); fixed yielding decelerates
    while another vehicle nearer the centre is within the radius, else accelerates; priority to
    the right only yields to a vehicle coming from the approach on the learner's right.
    steps (B,): decisions taken; x, y, on_road, approach (an index into env.APPROACHES): (B, 5)
    per vehicle in road order; learner_slots (B, k): the vehicle of each learner."""
    keep = np.where((steps % 2 == 0) == (kind == KEEP_A), E.ACCELERATE, E.DECELERATE)[:, None]
    r = np.sqrt(x * x + y * y)                                         # (B, 5) [m] from the centre
    d = np.sqrt((x[:, :, None] - x[:, None]) ** 2 + (y[:, :, None] - y[:, None]) ** 2)    # (B, 5, 5)
    yields = on_road[:, None, :] & (r[:, None, :] < r[:, :, None]) & (d < radius[:, None, None])
    yields &= ~np.eye(x.shape[1], dtype=bool)
    yields &= (approach[:, None, :] == RIGHT_INDEX[approach][:, :, None]) | (kind != YIELD_RIGHT)[:, None, None]
    react = np.where(np.take_along_axis(yields.any(-1), learner_slots, 1), E.DECELERATE, E.ACCELERATE)
    return np.where((kind <= KEEP_D)[:, None], keep, react)


def batched_policy(kinds, radii):
    """policy(obs, venv) of a vector_env batch, row b behaving as kinds[b], radii[b]."""
    kinds, radii = np.asarray(kinds), np.asarray(radii, float)
    return lambda obs, venv: reactive_actions(kinds, radii, venv.steps, venv.x, venv.y, venv.on_road,
                                              APPROACH_OF_LANE[venv.lane], venv.learner_slots)


def env_policy(kind, radius):
    """policy(obs, env) of one env.IntersectionEnv episode (the same actions as in a batch)."""
    def policy(obs, env):
        x, y = (np.array([[c.body.position[i] for c in env.cars]]) for i in (0, 1))
        on_road = np.array([[c.on_road for c in env.cars]])
        approach = np.array([[E.APPROACHES.index(c.approach) for c in env.cars]])
        slots = np.array([[env.cars.index(c) for c in env.learners]])
        return reactive_actions(np.array([kind]), np.array([radius]), np.array([env.steps]), x, y, on_road,
                                approach, slots)[0]
    return policy


def simple_behaviours(length=SEQUENCE_LENGTH):
    """Every simple behaviour: [(name, kind, what it does)], the reactive ones first."""
    what = {"keep": "alternate accelerate and decelerate", "fixed": "yield to whoever is nearer the centre",
            "yield": "yield to the right"}
    return ([(name, "reactive", what[name.split("-")[0]]) for name, _, _ in reactive_behaviours()]
            + [(f"common-{plan_name(s)}", "common plan", "every learner takes this plan") for s in sequences(length)])


def behaviour_policy(name):
    """The policy(obs, env) of a simple behaviour by name (simple_behaviours)."""
    if name.startswith("common-"):
        return lambda obs, env: open_loop([name[len("common-"):]] * env.n_learners)(obs, env)
    return {name: env_policy(kind, radius) for name, kind, radius in reactive_behaviours()}[name]


# --- playing episodes and simulating vehicles alone -----------------------------------------------
def run_episode(env, policy, scenario):
    """One episode of `policy(obs, env)` on `scenario`; returns the last info."""
    obs, info = env.reset(options={"scenario": scenario})
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs, env))
        done = terminated or truncated
    return info


def play(scenarios, n_learners, behaviours):
    """Whether each episode succeeds: row b plays scenarios[b] with k = n_learners, every learner
    behaving as reactive behaviour behaviours[b] (a name), in one vector_env batch."""
    by_name = {name: (kind, radius) for name, kind, radius in reactive_behaviours()}
    kinds, radii = zip(*(by_name[name] for name in behaviours))
    return VE.play(list(scenarios), n_learners, batched_policy(kinds, radii))["success"]


@dataclass
class Solo:
    """One vehicle driven alone under each of its plans (one row each; background: one row)."""
    state: np.ndarray        # (Q, S, 4) [x, y [m], heading [rad], speed [m/s]] after each sub-step,
                             # NaN once it has crossed
    arrival: np.ndarray      # (Q,) decision at whose end it crossed (1 = the first); inf: never
    learner: bool


def solo_tracks(scenario, n_learners, length=SEQUENCE_LENGTH, known=None):
    """Every vehicle of `scenario` (k = n_learners) driven alone from reset, in road order (env.cars):
    a learner under each of the 2^length plans, a background vehicle holding its speed, for the
    whole episode (vector_env.drive_alone, bit for bit env.IntersectionEnv's trajectories), all
    in one batch. known: solo_tracks of the same scenario for a smaller k (the same vehicles in
    the same order), whose learners are not driven again. The tracks end at the last sub-step at
    which one of the vehicles is still on the road (every state after it would be NaN)."""
    start = VE.initial_state(scenario, n_learners)
    plans = np.concatenate([sequences(length), np.full((2 ** length, E.MAX_STEPS - length), E.ACCELERATE)], 1)
    reuse = [bool(known and learner and known[i].learner) for i, learner in enumerate(start["learner"])]
    drive = [i for i in range(len(reuse)) if not reuse[i]]
    actions = [plans if start["learner"][i] else np.full((1, E.MAX_STEPS), -1) for i in drive]
    rows = np.cumsum([0] + [len(a) for a in actions])
    vehicle = np.repeat(drive, [len(a) for a in actions])
    tracks = VE.drive_alone({key: value[vehicle] for key, value in start.items()}, np.concatenate(actions))
    used = np.flatnonzero(~np.isnan(tracks.speed).all(0))
    steps = max([used[-1] + 1 if len(used) else 0] + [solo.state.shape[1] for solo in known or []])
    state = np.stack([fit(getattr(tracks, key), steps) for key in ("x", "y", "heading", "speed")], -1)
    arrival = np.where(tracks.arrival == 0, np.inf, tracks.arrival).astype(float)
    driven = {i: Solo(state[lo:hi], arrival[lo:hi], bool(start["learner"][i])) for i, lo, hi in zip(drive, rows, rows[1:])}
    return [Solo(fit(known[i].state, steps), known[i].arrival, True) if reuse[i] else driven[i] for i in range(len(reuse))]


def fit(values, steps):
    """values (Q, S, ...) cut, or padded with NaN (off the road), to `steps` sub-steps on axis 1."""
    if values.shape[1] >= steps:
        return values[:, :steps]
    return np.concatenate([values, np.full((len(values), steps - values.shape[1], *values.shape[2:]), np.nan)], 1)


# --- pairs of vehicles and joint plans ------------------------------------------------------------
def take(solo, rows):
    """The Solo of the plans `rows` only."""
    return Solo(solo.state[rows], solo.arrival[rows], solo.learner)


def pair_status(u, w, lined=False):
    """Which plan pairs of two vehicles (u before w on the road) stay clear of each other:
    (ok, deadline), each (Qu, Qw), or (Q,) for plans lined up (lined: plan i of u with plan i of
    w). ok: no collision between them; deadline: the decision by whose end every learner must have
    crossed for ok to hold (inf: none), for an impact at the last sub-step of a decision in which
    the learner crosses and the background vehicle does not."""
    first, crash = (P.contacts_lined if lined else P.contacts)(u.state, w.state)
    arrival_u, arrival_w = (u.arrival, w.arrival) if lined else (u.arrival[:, None], w.arrival[None, :])
    with np.errstate(invalid="ignore"):
        decision = first // P.SUBSTEPS + 1                                  # the decision of the contact
        last = np.isfinite(first) & ~crash & (first % P.SUBSTEPS == P.SUBSTEPS - 1)
    crosses_u, crosses_w = arrival_u == decision, arrival_w == decision
    ok = np.isinf(first) | (last & crosses_u & crosses_w)
    deadline = np.full(first.shape, np.inf)
    if u.learner != w.learner:
        learner_crosses, background_crosses = (crosses_u, crosses_w) if u.learner else (crosses_w, crosses_u)
        late = last & learner_crosses & ~background_crosses
        ok = ok | late
        deadline[late] = decision[late]
    return ok, deadline


def with_background(solos):
    """Per learner (valid (Q,), deadline (Q,), arrival (Q,)): its plans that cross within the step
    limit and meet no background vehicle, and the deadline those meetings set (pair_status)."""
    per = []
    for i, solo in enumerate(solos):
        if not solo.learner:
            continue
        valid, deadline = np.isfinite(solo.arrival), np.full(len(solo.arrival), np.inf)
        for b, other in enumerate(solos):
            if not other.learner:          # its one track, lined up with each plan
                other = Solo(np.broadcast_to(other.state, solo.state.shape),
                             np.broadcast_to(other.arrival, solo.arrival.shape), False)
                ok, due = pair_status(*((solo, other) if i < b else (other, solo)), lined=True)
                valid &= ok
                deadline = np.minimum(deadline, due)
        per.append((valid, deadline, solo.arrival))
    return per


def common_plan_successes(solos, per):
    """(Q,) bool: which common plans (every learner the same plan) succeed."""
    learners = [s for s in solos if s.learner]
    success = np.all([v for v, _, _ in per], axis=0)
    latest = np.max([a for _, _, a in per], axis=0)
    deadline = np.min([d for _, d, _ in per], axis=0)
    rows = np.flatnonzero(success & (latest <= deadline))
    for u, w in itertools.combinations(learners, 2):
        ok = pair_status(take(u, rows), take(w, rows), lined=True)[0]
        rows = rows[ok]
    success[:] = False
    success[rows] = True
    return success


def learner_pairs(solos, per):
    """Per pair of learners (a, b), numbered among the learners: the ok table (Q, Q), computed
    for the plans valid for both only (the others are False)."""
    learners = [s for s in solos if s.learner]
    pairs = {}
    for a, b in itertools.combinations(range(len(learners)), 2):
        ra, rb = np.flatnonzero(per[a][0]), np.flatnonzero(per[b][0])
        table = np.zeros((len(per[a][0]), len(per[b][0])), bool)
        table[np.ix_(ra, rb)] = pair_status(take(learners[a], ra), take(learners[b], rb))[0]
        pairs[a, b] = table
    return pairs


def joint_search(per, pairs):
    """With 3 learners: (the number of joint plans that succeed, one of them as (q0, q1, q2), or
    None): the last in plan order, the one that accelerates most, among those that need no
    deadline if there are any. A joint plan succeeds when each plan is valid, every pair is ok and
    the latest arrival is no later than the earliest deadline; counted by boolean matrix products
    over the distinct deadlines (d: every deadline >= d and every arrival <= d, minus every
    deadline > d), so no joint plan is enumerated."""
    c01, c02, c12 = (pairs[k].astype(np.float32) for k in ((0, 1), (0, 2), (1, 2)))
    deadlines = np.unique(np.concatenate([d for _, d, _ in per]))
    total, found = 0, None
    for d in deadlines[::-1]:      # inf first: plans that need no deadline
        counts = []
        for strict in (False, True):
            if strict and np.isinf(d):
                counts.append(0)
                continue
            m = [(v & ((dl > d) if strict else (dl >= d)) & (a <= d)).astype(np.float32) for v, dl, a in per]
            through = (c01 * m[0][:, None] * m[1][None]) @ (c12 * m[2][None])       # (Q, Q): via learner 1
            ways = through * c02
            counts.append(int(ways.astype(np.int64).sum()))
            if not strict and found is None and counts[0] > 0:
                found = _last_plan(ways, c01, c12, m)
        total += counts[0] - counts[1]
    return total, found


def _last_plan(ways, c01, c12, m):
    """The last joint plan in plan order (the one that accelerates most) among `ways` > 0."""
    i, k = np.argwhere(ways > 0)[-1]
    j = np.flatnonzero((c01[i] * m[1] * c12[:, k]) > 0)[-1]
    return int(i), int(j), int(k)


# --- one configuration --------------------------------------------------------------------------
@dataclass
class Examined:
    """What examine found on one configuration."""
    simple: str = None       # the first simple behaviour that succeeds (simple_behaviours order); None: none
    plan: tuple = None       # a joint plan that succeeds, one plan name per learner (3 learners); None: none found
    successes: int = None    # how many joint plans succeed (3 learners; None: not searched)
    replayed: bool = None    # the plan succeeded when played in env.IntersectionEnv
    solos: list = None       # the solo tracks it used (solo_tracks), if it needed them

    def chance(self, length=SEQUENCE_LENGTH, learners=3):
        return None if self.successes is None else self.successes / 2 ** (length * learners)


def first_reactive(scenarios, n_learners):
    """For each scenario, the first reactive behaviour that succeeds on it with k = n_learners
    (reactive_behaviours order), or None: every behaviour on every scenario in one batch."""
    names = [name for name, _, _ in reactive_behaviours()]
    if not scenarios:
        return []
    success = play([s for s in scenarios for _ in names], n_learners, names * len(scenarios)).reshape(-1, len(names))
    return [names[int(np.argmax(row))] if row.any() else None for row in success]


def examine(scenario, n_learners=3, length=SEQUENCE_LENGTH, reactive=False, known=None):
    """Try every simple behaviour on `scenario` with k = n_learners, stopping at the first that
    succeeds (the reactive ones played as episodes, the common plans predicted from the solo
    tracks); then, with 3 learners, search the joint plans and replay the one found in the env.
    reactive: first_reactive's answer for this scenario when it is known already (False: not);
    known: an Examined of the same scenario with fewer learners, whose solo tracks are reused."""
    simple = first_reactive([scenario], n_learners)[0] if reactive is False else reactive
    if simple:
        return Examined(simple=simple)
    solos = solo_tracks(scenario, n_learners, length, known.solos if known else None)
    per = with_background(solos)
    common = common_plan_successes(solos, per)
    if common.any():
        return Examined(simple="common-" + plan_name(sequences(length)[np.argmax(common)]), solos=solos)
    if n_learners != 3:
        return Examined(solos=solos)
    if not all(v.any() for v, _, _ in per):
        return Examined(successes=0, solos=solos)
    successes, found = joint_search(per, learner_pairs(solos, per))
    if found is None:
        return Examined(successes=0, solos=solos)
    plan = tuple(plan_name(sequences(length)[q]) for q in found)
    replayed = run_episode(E.IntersectionEnv([scenario], 3), open_loop(plan), scenario)["success"]
    return Examined(plan=plan, successes=successes, replayed=bool(replayed), solos=solos)
