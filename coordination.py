"""Configurations that need coordination (MAPS §4.2.2): the simple behaviours, solvability over
per-learner plans, and the check that puts them together. Not the paper's method: the paper asks
that every scenario be solvable and that "simple reactive behaviors such as fixed yielding" not
resolve it; this module decides both. Needs env.py and planner.py beside it.

    import coordination as C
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
import planner as P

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


def keep_speed(start):
    """Every learner alternates accelerate and decelerate, starting with `start`, all episode."""
    other = E.DECELERATE if start == E.ACCELERATE else E.ACCELERATE
    return lambda obs, env: np.full(env.n_learners, start if env.steps % 2 == 0 else other)


def yielding(radius, right_only=False):
    """Every learner decelerates while another vehicle nearer the centre is within `radius` of it
    (right_only: a vehicle coming from the approach on its right), else accelerates."""
    def policy(obs, env):
        actions = np.full(env.n_learners, E.ACCELERATE)
        for i, car in enumerate(env.learners):
            if not car.on_road:
                continue
            r = np.linalg.norm(car.body.position)
            for other in env.cars:
                if other is car or not other.on_road or (right_only and other.approach != RIGHT_OF[car.approach]):
                    continue
                if np.linalg.norm(other.body.position) < r and \
                        np.linalg.norm(other.body.position - car.body.position) < radius:
                    actions[i] = E.DECELERATE
                    break
        return actions
    return policy


def reactive_behaviours():
    """The simple behaviours that are not plans, played as episodes: [(name, policy)]."""
    return ([(f"keep-speed-{LETTERS[a]}", keep_speed(a)) for a in (E.ACCELERATE, E.DECELERATE)]
            + [(f"fixed-yield-{r}m", yielding(r)) for r in RADII]
            + [(f"yield-right-{r}m", yielding(r, right_only=True)) for r in RADII])


def simple_behaviours(length=SEQUENCE_LENGTH):
    """Every simple behaviour: [(name, kind, what it does)], the reactive ones first."""
    what = {"keep": "alternate accelerate and decelerate", "fixed": "yield to whoever is nearer the centre",
            "yield": "yield to the right"}
    return ([(name, "reactive", what[name.split("-")[0]]) for name, _ in reactive_behaviours()]
            + [(f"common-{plan_name(s)}", "common plan", "every learner takes this plan") for s in sequences(length)])


def behaviour_policy(name):
    """The policy(obs, env) of a simple behaviour by name (simple_behaviours)."""
    if name.startswith("common-"):
        return lambda obs, env: open_loop([name[len("common-"):]] * env.n_learners)(obs, env)
    return dict(reactive_behaviours())[name]


# --- playing episodes and simulating vehicles alone -----------------------------------------------
def run_episode(env, policy, scenario):
    """One episode of `policy(obs, env)` on `scenario`; returns the last info."""
    obs, info = env.reset(options={"scenario": scenario})
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs, env))
        done = terminated or truncated
    return info


def play(scenario, n_learners, policies):
    """Whether each policy succeeds on `scenario` with k = n_learners (one episode each)."""
    env = E.IntersectionEnv([scenario], n_learners)
    return [bool(run_episode(env, policy, scenario)["success"]) for policy in policies]


@dataclass
class Solo:
    """One vehicle driven alone under each of its plans (one row each; background: one row)."""
    position: np.ndarray     # (Q, S, 2) [m] after each sub-step, NaN once it has crossed
    heading: np.ndarray      # (Q, S) [rad]
    speed: np.ndarray        # (Q, S) [m/s]
    arrival: np.ndarray      # (Q,) decision at whose end it crossed (1 = the first); inf: never
    learner: bool
    body: object             # its highway-env body at reset (size, for the collision test)


def solo_tracks(scenario, n_learners, length=SEQUENCE_LENGTH):
    """Every vehicle of `scenario` (k = n_learners) driven alone from reset, in road order: a
    learner under each of the 2^length plans (a tree: plans that share a prefix share its
    simulation; once it has crossed the rest of a plan does not matter), a background vehicle
    holding its speed. Steps copies of the env's bodies as IntersectionEnv does (planner.drive)."""
    env = E.IntersectionEnv([scenario], n_learners)
    env.reset(options={"scenario": scenario})
    steps = E.MAX_STEPS * P.SUBSTEPS
    out = []
    for car in env.cars:
        rows = 2 ** length if car.learner else 1
        solo = Solo(np.full((rows, steps, 2), np.nan), np.full((rows, steps), np.nan),
                    np.full((rows, steps), np.nan), np.full(rows, np.inf), car.learner, car.body)

        def fill(track, lo, hi):
            n = len(track.speed)
            solo.position[lo:hi, :n], solo.heading[lo:hi, :n], solo.speed[lo:hi, :n] = \
                track.position, track.heading, track.speed
            solo.arrival[lo:hi] = np.inf if track.arrival is None else track.arrival

        def grow(body, track, depth, lo, hi):
            if track.arrival is not None or depth == length:
                if track.arrival is None:
                    track = track + P.drive(car, body, E.ACCELERATE, E.MAX_STEPS - depth)
                fill(track, lo, hi)
                return
            middle = (lo + hi) // 2
            for action, (a, b) in ((E.DECELERATE, (lo, middle)), (E.ACCELERATE, (middle, hi))):
                twin = P.clone(body)
                grow(twin, track + P.drive(car, twin, action, 1), depth + 1, a, b)

        empty = P.Track(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
        if car.learner:
            grow(P.clone(car.body), empty, 0, 0, rows)
        else:
            fill(P.drive(car, P.clone(car.body), None, E.MAX_STEPS), 0, 1)
        out.append(solo)
    return out


# --- pairs of vehicles and joint plans ------------------------------------------------------------
def pair_status(u, w):
    """Which plan pairs of two vehicles (u before w on the road) stay clear of each other:
    (ok, deadline), each (Qu, Qw). ok: no collision between them; deadline: the decision by whose
    end every learner must have crossed for ok to hold (inf: none), for an impact at the last
    sub-step of a decision in which the learner crosses and the background vehicle does not."""
    first, crash = P.contacts((u.position, u.heading, u.speed), (w.position, w.heading, w.speed), u.body, w.body)
    with np.errstate(invalid="ignore"):
        decision = first // P.SUBSTEPS + 1                                  # the decision of the contact
        last = np.isfinite(first) & ~crash & (first % P.SUBSTEPS == P.SUBSTEPS - 1)
    crosses_u, crosses_w = u.arrival[:, None] == decision, w.arrival[None, :] == decision
    ok = np.isinf(first) | (last & crosses_u & crosses_w)
    deadline = np.full(first.shape, np.inf)
    if u.learner != w.learner:
        learner_crosses, background_crosses = (crosses_u, crosses_w) if u.learner else (crosses_w, crosses_u)
        late = last & learner_crosses & ~background_crosses
        ok |= late
        deadline[late] = decision[late]
    return ok, deadline


def pair_tables(solos):
    """pair_status of every pair of vehicles but two background ones: {(u, w): (ok, deadline)}."""
    return {(u, w): pair_status(solos[u], solos[w]) for u, w in itertools.combinations(range(len(solos)), 2)
            if solos[u].learner or solos[w].learner}


def common_plan_successes(solos, tables):
    """(Q,) bool: which common plans (every learner the same plan) succeed."""
    learners = [s for s in solos if s.learner]
    success = np.all([np.isfinite(s.arrival) for s in learners], axis=0)
    latest = np.max([s.arrival for s in learners], axis=0)
    deadline = np.full(len(success), np.inf)
    for (u, w), (ok, due) in tables.items():
        pick = np.diagonal if solos[u].learner and solos[w].learner else np.ravel
        success &= pick(ok)
        deadline = np.minimum(deadline, pick(due))
    return success & (latest <= deadline)


def learner_tables(solos, tables):
    """The joint search's inputs: per learner (valid (Q,), deadline (Q,), arrival (Q,)), from its
    pairs with the background; per pair of learners (a, b), numbered among the learners, the ok
    table (Q, Q)."""
    learners = [i for i, s in enumerate(solos) if s.learner]
    per = []
    for i in learners:
        valid, deadline = np.isfinite(solos[i].arrival), np.full(len(solos[i].arrival), np.inf)
        for (u, w), (ok, due) in tables.items():
            if i in (u, w) and not solos[w if u == i else u].learner:
                valid &= ok.ravel()
                deadline = np.minimum(deadline, due.ravel())
        per.append((valid, deadline, solos[i].arrival))
    pairs = {(a, b): tables[learners[a], learners[b]][0] for a, b in itertools.combinations(range(len(learners)), 2)}
    return per, pairs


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

    def chance(self, length=SEQUENCE_LENGTH, learners=3):
        return None if self.successes is None else self.successes / 2 ** (length * learners)


def examine(scenario, n_learners=3, length=SEQUENCE_LENGTH, search=True):
    """Try every simple behaviour on `scenario` with k = n_learners, stopping at the first that
    succeeds (the reactive ones played as episodes, the common plans predicted from the solo
    tracks); then, with 3 learners and `search`, search the joint plans and replay the one found."""
    for name, policy in reactive_behaviours():
        if play(scenario, n_learners, [policy])[0]:
            return Examined(simple=name)
    solos = solo_tracks(scenario, n_learners, length)
    tables = pair_tables(solos)
    common = common_plan_successes(solos, tables)
    if common.any():
        return Examined(simple="common-" + plan_name(sequences(length)[np.argmax(common)]))
    if not search or n_learners != 3:
        return Examined()
    successes, found = joint_search(*learner_tables(solos, tables))
    if found is None:
        return Examined(successes=0)
    plan = tuple(plan_name(sequences(length)[q]) for q in found)
    return Examined(plan=plan, successes=successes, replayed=play(scenario, 3, [open_loop(plan)])[0])
