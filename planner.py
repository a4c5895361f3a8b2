"""A privileged centralized planner: receding-horizon search over joint open-loop plans.

Not the paper's method. It reads every vehicle's simulator state (highway-env bodies), which no
MAPS agent sees, and plans for all learners at once: the reference row of the generalization table,
the teacher of imitation. Its single-vehicle tracks and pairwise contact tables (contacts,
contacts_lined) are also what coordination.py decides solvability with (MAPS §4.2.2), over a
broader plan family than the planner's.

    import planner
    actions = planner.planner_policy(obs, env)   # same signature as scenarios.rule_policy
    plan = planner.search(env)                   # the best joint plan from env's current state

Plans. Each learner's candidate plans are "decelerate for n decisions, then accelerate until it
has crossed", n = 0..N_DECELERATE; a joint plan picks one per learner (9^k of
them). Re-planned at every decision, the plan's first actions are taken. A plan n > 0 one
decision later is plan n - 1, so a joint plan that succeeds stays available: once the planner
has found a success it keeps one, and each re-plan can only shorten the predicted travel time.

Exact prediction without joint rollouts. In env.py no vehicle reacts to another: learners track
their own target speed, background vehicles hold 20 m/s, each along a fixed route (no IDM).
Until the first collision a vehicle's trajectory therefore depends on its own actions only, and
a joint plan succeeds iff every learner arrives within the step limit and no two vehicles touch
while both are on the road. So each vehicle is simulated alone (a copy of its body, stepped as
IntersectionEnv._simulate steps it) under each of its plans, and each pair of trajectories is
checked with highway-env's collision test (RoadObject.handle_collisions as Road.step calls it,
vectorized bit for bit by vector_env.collision_test): 9 single-vehicle rollouts per learner
(sharing their deceleration prefix) and 81 plan pairs per pair of learners stand for 9^k joint
rollouts, with the same floating-point trajectories. One conservative difference: a pair about to
touch within the next 1/15 s ("will intersect") counts as a collision even when the simulator
would have removed an arriving vehicle first (coordination.pair_status makes that exception).
tests/test_planner.py checks the prediction against env.step.

Objective. Among joint plans that succeed, the smallest sum of learner travel times [steps] (ties:
the first in plan order, fewest decelerations for the first learner, then the second, ...); when
none succeeds, the one whose first collision comes latest, so that the next re-plan starts from
the most room. Needs env.py and vector_env.py beside it.
"""
import copy
from dataclasses import dataclass

import numpy as np

import env as E
import vector_env as VE

N_DECELERATE = 8        # longest deceleration prefix of a plan [decisions]: n = 0..8
PLANS = N_DECELERATE + 1
DT = 1.0 / E.SIMULATION_FREQUENCY     # [s] one simulation sub-step
SUBSTEPS = E.SIMULATION_FREQUENCY // E.POLICY_FREQUENCY
REACH_SLACK = 1e-6      # [m] widens the vectorized pre-check so no rounding skips an exact check


def plan_action(n, t):
    """Action of plan n ("decelerate n times, then accelerate") at its t-th decision."""
    return E.DECELERATE if t < n else E.ACCELERATE


# --- one vehicle alone --------------------------------------------------------------------------
def clone(body):
    """A copy of a highway-env body that can be stepped without touching the original: the same
    road network, its own position, action and route (next_lane pops the route)."""
    twin = copy.copy(body)
    twin.position = body.position.copy()
    twin.action = dict(body.action)
    twin.route = list(body.route)
    return twin


@dataclass
class Track:
    """A vehicle's trajectory from the current decision: its state after each simulation sub-step
    while it is on the road, and the decision at which it crossed (None: not within the limit)."""
    position: np.ndarray    # (S, 2) [m]
    heading: np.ndarray     # (S,) [rad]
    speed: np.ndarray       # (S,) [m/s]
    arrival: int = None     # [decisions from now]

    def __add__(self, later):
        return Track(np.concatenate([self.position, later.position]),
                     np.concatenate([self.heading, later.heading]),
                     np.concatenate([self.speed, later.speed]),
                     None if later.arrival is None else len(self.speed) // SUBSTEPS + later.arrival)


def drive(car, body, action, decisions):
    """Step `body` (a clone of car.body) alone for up to `decisions` decisions, taking `action`
    at each (None: keep the target speed, as background vehicles do); stops once it has crossed."""
    position, heading, speed = [], [], []
    for t in range(decisions):
        if action is not None:   # the action's effect on the target speed, as in env.step
            delta = E.DELTA_SPEED if action == E.ACCELERATE else -E.DELTA_SPEED
            body.target_speed = float(np.clip(body.target_speed + delta, *E.SPEED_RANGE))
        for _ in range(SUBSTEPS):
            body.act()
            body.step(DT)
            position.append(body.position.copy())
            heading.append(body.heading)
            speed.append(body.speed)
        if E.Car(car.approach, car.turn, car.learner, body).has_arrived():
            return Track(np.array(position), np.array(heading), np.array(speed), t + 1)
    return Track(np.array(position).reshape(-1, 2), np.array(heading), np.array(speed), None)


def learner_tracks(car, decisions):
    """The PLANS tracks of a learner, plan n = decelerate n times then accelerate: the shared
    deceleration prefix is simulated once and each plan branches off it."""
    body, prefix, tracks = clone(car.body), Track(np.zeros((0, 2)), np.zeros(0), np.zeros(0)), []
    for n in range(PLANS):
        if prefix.arrival is not None or n >= decisions:    # crossed (or out of time) while braking
            tracks.append(prefix)
            continue
        tracks.append(prefix + drive(car, clone(body), E.ACCELERATE, decisions - n))
        if n < N_DECELERATE:
            prefix = prefix + drive(car, body, E.DECELERATE, 1)
    return tracks


# --- pairs of vehicles --------------------------------------------------------------------------
def stack(tracks, length):
    """Position (P, length, 2), heading and speed (P, length) of P tracks, NaN once one has ended."""
    out = [np.full((len(tracks), length, 2), np.nan), np.full((len(tracks), length), np.nan),
           np.full((len(tracks), length), np.nan)]
    for p, t in enumerate(tracks):
        out[0][p, :len(t.speed)], out[1][p, :len(t.speed)], out[2][p, :len(t.speed)] = t.position, t.heading, t.speed
    return out


def touch(a, b):
    """What highway-env's RoadObject.handle_collisions(b, DT) (a checking b, as Road.step calls it)
    finds for n state pairs: (impact, crash), each (n,) bool. impact: the bodies will intersect
    within DT (both get an impact, and are crashed at their next sub-step); crash: they intersect
    now (crashed at once). a, b: (n, 4) states [x, y, heading, speed]; vector_env.collision_test,
    bit for bit highway-env's test."""
    crash, impact, _, _ = VE.collision_test(tuple(a.T), tuple(b.T))
    return impact, crash


def states(tracks):
    """(P, S, 4) states [x, y, heading, speed] of stacked tracks (stack's three arrays)."""
    return np.concatenate([tracks[0], tracks[1][..., None], tracks[2][..., None]], -1)


def groups(rows):
    """Rows (n, 4) grouped by identical state (tracks that share their past, bit for bit):
    (first row of each group (g,), the rows sorted by group (n,), where each group starts there (g + 1,))."""
    keys = np.ascontiguousarray(rows).view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first, group, counts = np.unique(keys, return_index=True, return_inverse=True, return_counts=True)
    return first, np.argsort(group, kind="stable"), np.concatenate([[0], np.cumsum(counts)])


def contacts(sa, sb):
    """The first contact of every pair of tracks: (first, crash), each (Pa, Pb). first: the sub-step
    at which highway-env's collision test (touch, a checking b) first finds an impact or a crash
    while both are on the road (np.inf: never); crash: whether that first contact is a crash (the
    bodies intersect) rather than an impact only, which becomes a crash at the next sub-step unless
    the vehicle has left the road by then. sa, sb: (Pa, S, 4), (Pb, S, 4) states (`states`).

    Sub-step by sub-step: tracks that share their past share their state, so each distinct state
    is tested once; a bounding-box filter and the spherical pre-check leave few pairs for touch."""
    first = np.full((len(sa), len(sb)), np.inf)
    crash = np.zeros(first.shape, bool)
    reach = VE.DIAGONAL + REACH_SLACK
    for s in range(min(sa.shape[1], sb.shape[1])):
        ia, ib = np.flatnonzero(~np.isnan(sa[:, s, 3])), np.flatnonzero(~np.isnan(sb[:, s, 3]))
        if not len(ia) or not len(ib):
            continue
        ra = reach + np.nanmax(sa[ia, s, 3]) * DT          # no pair farther apart can touch now
        pa, pb = sa[ia, s, :2], sb[ib, s, :2]
        ia = ia[np.all((pa >= pb.min(0) - ra) & (pa <= pb.max(0) + ra), 1)]
        ib = ib[np.all((pb >= pa.min(0) - ra) & (pb <= pa.max(0) + ra), 1)]
        if not len(ia) or not len(ib):
            continue
        (fa, oa, ca), (fb, ob, cb) = groups(sa[ia, s]), groups(sb[ib, s])
        xa, xb = sa[ia[fa], s], sb[ib[fb], s]                        # one state per group
        gap = np.linalg.norm(xb[None, :, :2] - xa[:, None, :2], axis=-1)
        u, v = np.nonzero(gap <= reach + xa[:, 3:4] * DT)
        if not len(u):
            continue
        open_ = np.isinf(first[ia[fa[u]], ib[fb[v]]])   # no contact yet (a group shares its past)
        u, v = u[open_], v[open_]
        single = (ca[u + 1] - ca[u] == 1) & (cb[v + 1] - cb[v] == 1)
        impact, hard = touch(xa[u], xb[v])
        alone = impact & single                 # one track each side: set directly (no contact yet)
        first[ia[fa[u[alone]]], ib[fb[v[alone]]]] = s
        crash[ia[fa[u[alone]]], ib[fb[v[alone]]]] = hard[alone]
        for g, h, c in zip(u[impact & ~alone], v[impact & ~alone], hard[impact & ~alone]):
            block = np.ix_(ia[oa[ca[g]:ca[g + 1]]], ib[ob[cb[h]:cb[h + 1]]])
            new = np.isinf(first[block])
            first[block] = np.where(new, s, first[block])
            crash[block] = np.where(new, c, crash[block])
    return first, crash


def contacts_lined(sa, sb):
    """contacts for n pairs of tracks lined up (track i of sa with track i of sb): (first, crash), each (n,)."""
    with np.errstate(invalid="ignore"):     # NaN: one of the two has left the road
        gap = np.sqrt((sb[..., 0] - sa[..., 0]) ** 2 + (sb[..., 1] - sa[..., 1]) ** 2)   # (n, S) [m]
        near = gap <= VE.DIAGONAL + sa[..., 3] * DT + REACH_SLACK
    i, s = np.nonzero(near)                                                        # in (i, s) order
    impact, hard = touch(sa[i, s], sb[i, s])
    rows, at = np.unique(i[impact], return_index=True)                             # each pair's first
    first, crash = np.full(len(sa), np.inf), np.zeros(len(sa), bool)
    first[rows], crash[rows] = s[impact][at], hard[impact][at]
    return first, crash


def contact_table(tracks_a, tracks_b):
    """(len(tracks_a), len(tracks_b)): the first sub-step at which each pair of tracks touches
    (np.inf: never while both are on the road), by highway-env's own test with the vehicle earlier
    on the road (a) checking the later one (b), as Road.step does (contacts)."""
    length = max(len(t.speed) for t in (*tracks_a, *tracks_b))
    return contacts(states(stack(tracks_a, length)), states(stack(tracks_b, length)))[0]


# --- the joint plan -----------------------------------------------------------------------------
@dataclass
class JointPlan:
    success: bool            # predicted: every learner crosses, no collision
    decelerations: np.ndarray   # (k,) n of each learner's plan (0 for learners that have crossed)
    travel_time: float          # predicted sum over learners on the road of decisions until crossing
    first_collision: float      # [sub-steps from now] np.inf if none is predicted


def predict(env):
    """Predicted outcome of every joint plan from env's current state.

    Returns (first, travel, learners): arrays of shape (PLANS,) * len(learners), one axis per
    learner still on the road (`learners`, their indices in env.learners): the first collision
    [sub-steps from now] (np.inf: none) and the sum of the learners' travel times [decisions from
    now] (np.inf: one does not cross within the step limit)."""
    decisions = E.MAX_STEPS - env.steps
    cars = [c for c in env.cars if c.on_road]
    learners = [i for i, c in enumerate(env.learners) if c.on_road]
    axis = {id(env.learners[i]): a for a, i in enumerate(learners)}
    tracks = [learner_tracks(c, decisions) if c.learner else [drive(c, clone(c.body), None, decisions)]
              for c in cars]

    def view(*pair):   # the broadcast shape of a table over the plans of these cars
        shape = [1] * len(learners)
        for car in pair:
            if car.learner:
                shape[axis[id(car)]] = PLANS
        return shape

    first = np.full((PLANS,) * len(learners), np.inf)
    for u in range(len(cars)):
        for w in range(u + 1, len(cars)):
            table = contact_table(tracks[u], tracks[w])
            first = np.minimum(first, table.reshape(view(cars[u], cars[w])))
    travel = np.zeros_like(first)
    for car, ts in zip(cars, tracks):
        if car.learner:
            times = np.array([np.inf if t.arrival is None else t.arrival for t in ts], float)
            travel = travel + times.reshape(view(car))
    return first, travel, learners


def search(env):
    """The best joint plan from env's current state (module docstring: plans, objective)."""
    first, travel, learners = predict(env)
    success = np.isinf(first) & np.isfinite(travel)
    best = np.argmin(np.where(success, travel, np.inf)) if success.any() else np.argmax(first)
    index = np.unravel_index(best, first.shape)
    decelerations = np.zeros(env.n_learners, int)
    decelerations[learners] = index
    return JointPlan(bool(success[index]), decelerations, float(travel[index]), float(first[index]))


def planner_policy(obs, env):
    """Receding horizon: search the joint plans from the current state, take their first actions."""
    plan = search(env)
    return np.array([plan_action(n, 0) for n in plan.decelerations])
