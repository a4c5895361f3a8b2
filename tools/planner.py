"""A privileged centralized planner: receding-horizon search over joint open-loop plans.

Not the paper's method. It reads every vehicle's simulator state (highway-env bodies), which no
MAPS agent sees, and plans for all learners at once: the reference row of the generalization table,
the teacher of imitation. Its single-vehicle tracks and pairwise contact tables (contacts,
contacts_lined) are also what tools/coordination.py decides solvability with (MAPS §4.2.2), over a
broader plan family than the planner's.

    from tools import planner
    actions = planner.planner_policy(obs, env)   # same signature as tools.rule.rule_policy
    plan = planner.search(env)                   # the best joint plan from env's current state
    actions = planner.margin_planner_policy(obs, env)          # the margin planner (a teacher)
    info = vector_env.play(scenarios, 3, planner.vector_policy())   # many episodes in one batch
    actions = planner.planner_actions(venv, rows)              # (len(rows), k) of a vector env

Plans. Each learner's candidate plans are "decelerate for n decisions, then accelerate until it
has crossed", n = 0..N_DECELERATE; a joint plan picks one per learner (9^k of
them). Re-planned at every decision, the plan's first actions are taken. A plan n > 0 one
decision later is plan n - 1, so a joint plan that succeeds stays available: once the planner
has found a success it keeps one, and each re-plan can only shorten the predicted travel time.

Exact prediction without joint rollouts. In env.py no vehicle reacts to another: learners track
their own target speed, background vehicles hold 20 m/s, each along a fixed route (no IDM).
Until the first collision a vehicle's trajectory therefore depends on its own actions only, and
a joint plan succeeds iff every learner arrives within the step limit and no two vehicles touch
while both are on the road. So each vehicle is simulated alone from its current state (read from
its highway-env body, or from a vector_env row) under each of its plans, all of them in one
vector_env.drive_alone batch (bit for bit env.IntersectionEnv's trajectories), and each pair of
trajectories is checked with highway-env's collision test (RoadObject.handle_collisions as
Road.step calls it, vectorized bit for bit by vector_env.collision_test), all the pairs lined up
in one array: 9 single-vehicle rollouts per learner and 81 plan pairs per pair of learners stand
for 9^k joint rollouts, with the same floating-point trajectories. One conservative difference: a
pair about to touch within the next 1/15 s ("will intersect") counts as a collision even when the
simulator would have removed an arriving vehicle first (coordination.pair_status makes that
exception). tests/test_planner.py checks the prediction against env.step. vector_policy searches
every running row of a vector env at once (the situations of many episodes in one batch) and
chooses for each row what planner_policy chooses on the same state.

Objective. Among joint plans that succeed, the smallest sum of learner travel times [steps] (ties:
the first in plan order, fewest decelerations for the first learner, then the second, ...); when
none succeeds, the one whose first collision comes latest, so that the next re-plan starts from
the most room.

Margin (ours; the teacher "planner-margin"). The planner keeps no room: its plans graze other
vehicles (on some of the 72 a learner passes 0.4 m from another), so a copy that is right on
nearly every decision still collides. With a margin m [m] the search also finds, for each joint
plan, the first sub-step at which a learner's rectangle and another vehicle's, each enlarged by
m / 2 on every side, overlap (breaches_lined: until then the two bodies stay at least m apart);
among the plans that succeed it takes those that never do (then the shortest), and where none
keeps the margin the one that breaks it latest. This test, not "the plan still succeeds when one
of its actions is flipped", because it is one more lined-up check of the same track pairs, while
flipped actions need tracks outside the plan family. Plan n > 0 one decision later is plan n - 1,
so once a plan keeps the margin one is kept. MARGIN = 1.5 m: two vehicles passing each other in
adjacent lanes (4 m lanes, 2 m wide cars) are 2 m apart, so a margin of 2 m or more would forbid
every such pass.
Needs env.py and vector_env.py (the repository root).
"""
from dataclasses import dataclass

import numpy as np

import env as E
import vector_env as VE

N_DECELERATE = 8        # longest deceleration prefix of a plan [decisions]: n = 0..8
PLANS = N_DECELERATE + 1
DT = 1.0 / E.SIMULATION_FREQUENCY     # [s] one simulation sub-step
SUBSTEPS = E.SIMULATION_FREQUENCY // E.POLICY_FREQUENCY
REACH_SLACK = 1e-6      # [m] widens the vectorized pre-check so no rounding skips an exact check
MARGIN = 1.5            # [m] the margin planner's gap between a learner and another vehicle (ours)
CHUNK = 4096            # track pairs checked at once (bounds the memory of a batch)
BATCH = 256             # situations driven in one drive_alone batch by vector_policy
STATE_KEYS = ("lane", "x", "y", "heading", "speed", "target_speed", "crashed", "impact", "impact_x", "impact_y")


def plan_action(n, t):
    """Action of plan n ("decelerate n times, then accelerate") at its t-th decision."""
    return E.DECELERATE if t < n else E.ACCELERATE


# --- where the vehicles are: one configuration's situation at a decision --------------------------
@dataclass
class Situation:
    """The vehicles on the road at a decision, as vector_env.drive_alone starts them."""
    start: dict              # STATE_KEYS -> (n,) arrays, in env.cars (Road.step) order
    learner: np.ndarray      # (n,) bool
    learners: list           # the learners on the road, as indices into env.learners
    n_learners: int          # k
    decisions: int           # decisions left before the step limit


def route_lane(car):
    """The lane id (vector_env: route * 3 + stage) of the lane a highway-env car follows."""
    route = E.route_for(car.approach, car.turn)
    stage = [index[:2] for index in route].index(car.body.target_lane_index[:2])
    return 3 * VE.ROUTE_ID[(car.approach, car.turn)] + stage


def situation(env):
    """An env.IntersectionEnv's current decision (its highway-env bodies read, none changed)."""
    cars = [c for c in env.cars if c.on_road]
    impact = [c.body.impact for c in cars]
    start = {"lane": np.array([route_lane(c) for c in cars], int),
             "x": np.array([c.body.position[0] for c in cars]), "y": np.array([c.body.position[1] for c in cars]),
             "heading": np.array([c.body.heading for c in cars], float),
             "speed": np.array([c.body.speed for c in cars], float),
             "target_speed": np.array([c.body.target_speed for c in cars], float),
             "crashed": np.array([c.body.crashed for c in cars], bool),
             "impact": np.array([i is not None for i in impact], bool),
             "impact_x": np.array([0.0 if i is None else i[0] for i in impact]),
             "impact_y": np.array([0.0 if i is None else i[1] for i in impact])}
    return Situation(start, np.array([c.learner for c in cars], bool),
                     [i for i, c in enumerate(env.learners) if c.on_road], env.n_learners, E.MAX_STEPS - env.steps)


def situations(venv, rows):
    """The current decision of rows `rows` of a vector_env.VectorIntersectionEnv."""
    out = []
    for b in rows:
        slots = np.flatnonzero(venv.on_road[b])
        start = {key: getattr(venv, key)[b, slots].copy() for key in STATE_KEYS}
        learners = [i for i, slot in enumerate(venv.learner_slots[b]) if venv.on_road[b, slot]]
        out.append(Situation(start, venv.learner[b, slots].copy(), learners, venv.n_learners,
                             E.MAX_STEPS - int(venv.steps[b])))
    return out


# --- every vehicle alone under each of its plans --------------------------------------------------
def tracks(cases):
    """Every vehicle of every situation driven alone (vector_env.drive_alone, one batch, bit for
    bit env.IntersectionEnv's trajectories): a learner under each plan n = 0..N_DECELERATE, a
    background vehicle holding its speed. Returns (state (N, S, 4) [x, y, heading, speed], NaN off
    the road or past the situation's step limit; arrival (N,) [decisions from now], inf: not within
    it; rows: per situation, per vehicle, the rows of its tracks)."""
    horizon = max(c.decisions for c in cases)
    plans = np.where(np.arange(horizon)[None] < np.arange(PLANS)[:, None], E.DECELERATE, E.ACCELERATE)
    start, actions, limit, rows, n = {k: [] for k in STATE_KEYS}, [], [], [], 0
    for case in cases:
        rows.append([])
        for v, learner in enumerate(case.learner):
            count = PLANS if learner else 1
            for key in STATE_KEYS:
                start[key].append(np.repeat(case.start[key][v:v + 1], count))
            actions.append(plans if learner else np.full((1, horizon), -1))
            limit.append(np.full(count, case.decisions))
            rows[-1].append(np.arange(n, n + count))
            n += count
    driven = VE.drive_alone({k: np.concatenate(v) for k, v in start.items()}, np.concatenate(actions))
    limit = np.concatenate(limit)
    used = np.flatnonzero(~np.isnan(driven.speed).all(0))
    steps = used[-1] + 1 if len(used) else 0       # every state after it is NaN
    state = np.stack([getattr(driven, key)[:, :steps] for key in ("x", "y", "heading", "speed")], -1)
    state[np.arange(steps)[None] >= (limit * SUBSTEPS)[:, None]] = np.nan
    arrival = np.where((driven.arrival == 0) | (driven.arrival > limit), np.inf, driven.arrival).astype(float)
    return state, arrival, rows


# --- pairs of vehicles --------------------------------------------------------------------------
def touch(a, b):
    """What highway-env's RoadObject.handle_collisions(b, DT) (a checking b, as Road.step calls it)
    finds for n state pairs: (impact, crash), each (n,) bool. impact: the bodies will intersect
    within DT (both get an impact, and are crashed at their next sub-step); crash: they intersect
    now (crashed at once). a, b: (n, 4) states [x, y, heading, speed]; vector_env.collision_test,
    bit for bit highway-env's test."""
    crash, impact, _, _ = VE.collision_test(tuple(a.T), tuple(b.T))
    return impact, crash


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
        dx, dy, within = xb[None, :, 0] - xa[:, None, 0], xb[None, :, 1] - xa[:, None, 1], reach + xa[:, 3:4] * DT
        u, v = np.nonzero(dx * dx + dy * dy <= within * within)     # squared: the slack covers the rounding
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


def enlarged_corners(x, y, heading, margin):
    """(n, 4) corner x and y of the vehicles' rectangles, each side pushed out by margin / 2 [m]
    (vector_env.corners of a rectangle margin longer and margin wider)."""
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    dx, dy = VE.CORNERS[0] + np.sign(VE.CORNERS[0]) * margin / 2, VE.CORNERS[1] + np.sign(VE.CORNERS[1]) * margin / 2
    return c * dx - s * dy + x[:, None], s * dx + c * dy + y[:, None]


def breaches_lined(sa, sb, margin):
    """(n,): the first sub-step at which the rectangles of tracks sa[i] and sb[i], each enlarged by
    margin / 2 on every side, overlap while both are on the road (np.inf: never). Until then the
    two bodies stay at least `margin` apart: two points of the bodies closer than that have a
    midpoint within margin / 2 of both, inside both enlarged rectangles."""
    with np.errstate(invalid="ignore"):
        gap = np.sqrt((sb[..., 0] - sa[..., 0]) ** 2 + (sb[..., 1] - sa[..., 1]) ** 2)
        near = gap <= np.hypot(VE.CORNERS[0][2] * 2 + margin, VE.CORNERS[1][1] * 2 + margin) + REACH_SLACK
    i, s = np.nonzero(near)
    a, b = sa[i, s], sb[i, s]
    still = np.zeros(len(i))
    overlap = VE.are_polygons_intersecting(enlarged_corners(*a[:, :3].T, margin), enlarged_corners(*b[:, :3].T, margin),
                                           (still, still), (still, still))[0]
    rows, at = np.unique(i[overlap], return_index=True)
    first = np.full(len(sa), np.inf)
    first[rows] = s[overlap][at]
    return first


def pair_tables(state, cases, rows, margin):
    """Per situation, per pair of its vehicles (u before w on the road): (u, w, first contact
    (Pu, Pw) [sub-steps from now] (contacts_lined), first margin breach (Pu, Pw), or None without
    a margin; between two background vehicles, whose tracks no plan changes, none is sought)."""
    pairs, ia, ib = [], [], []
    for c, case in enumerate(cases):
        for u in range(len(case.learner)):
            for w in range(u + 1, len(case.learner)):
                ru, rw = rows[c][u], rows[c][w]
                pairs.append((c, u, w, (len(ru), len(rw))))
                ia.append(np.repeat(ru, len(rw)))
                ib.append(np.tile(rw, len(ru)))
    ia, ib = (np.concatenate(v) if v else np.zeros(0, int) for v in (ia, ib))
    first, breach = np.full(len(ia), np.inf), np.full(len(ia), np.inf)
    for lo in range(0, len(ia), CHUNK):
        sa, sb = state[ia[lo:lo + CHUNK]], state[ib[lo:lo + CHUNK]]
        first[lo:lo + CHUNK] = contacts_lined(sa, sb)[0]
        if margin:
            breach[lo:lo + CHUNK] = breaches_lined(sa, sb, margin)
    out = [[] for _ in cases]
    starts = np.cumsum([0] + [np.prod(shape) for *_, shape in pairs])
    for (c, u, w, shape), lo, hi in zip(pairs, starts[:-1], starts[1:]):
        learners = cases[c].learner[u] or cases[c].learner[w]
        out[c].append((u, w, first[lo:hi].reshape(shape),
                       breach[lo:hi].reshape(shape) if margin and learners else None))
    return out


# --- the joint plan -----------------------------------------------------------------------------
@dataclass
class JointPlan:
    success: bool            # predicted: every learner crosses, no collision
    decelerations: np.ndarray   # (k,) n of each learner's plan (0 for learners that have crossed)
    travel_time: float          # predicted sum over learners on the road of decisions until crossing
    first_collision: float      # [sub-steps from now] np.inf if none is predicted
    first_breach: float = np.inf   # [sub-steps from now] when two vehicles come within the margin


def predict_many(cases, margin=0.0):
    """Predicted outcome of every joint plan of each situation: [(first, travel, breach)], arrays
    of shape (PLANS,) * (learners on the road), one axis per learner (Situation.learners): the
    first collision [sub-steps from now] (np.inf: none), the sum of the learners' travel times
    [decisions from now] (np.inf: one does not cross within the step limit) and, with a margin
    [m], the first sub-step at which a learner and another vehicle come within it (np.inf: never;
    always without one). One drive_alone batch for all the situations' vehicles, and lined-up
    contact checks of all their pairs of tracks."""
    state, arrival, rows = tracks(cases)
    tables = pair_tables(state, cases, rows, margin)
    out = []
    for case, case_rows, case_tables in zip(cases, rows, tables):
        axis = np.cumsum(case.learner) - 1          # each vehicle's learner axis

        def view(*vehicles):   # the broadcast shape of a table over these vehicles' plans
            shape = [1] * len(case.learners)
            for v in vehicles:
                if case.learner[v]:
                    shape[axis[v]] = PLANS
            return shape

        first = np.full((PLANS,) * len(case.learners), np.inf)
        breach = first.copy()
        for u, w, table, margin_table in case_tables:
            first = np.minimum(first, table.reshape(view(u, w)))
            if margin_table is not None:
                breach = np.minimum(breach, margin_table.reshape(view(u, w)))
        travel = np.zeros_like(first)
        for v in np.flatnonzero(case.learner):
            travel = travel + arrival[case_rows[v]].reshape(view(v))
        out.append((first, travel, breach))
    return out


def predict(env):
    """predict_many for an env.IntersectionEnv's current decision: (first, travel, learners),
    `learners` the learners on the road (indices into env.learners), one axis each."""
    case = situation(env)
    first, travel, _ = predict_many([case])[0]
    return first, travel, case.learners


def choose(case, first, travel, breach):
    """The best joint plan of one situation (module docstring: objective, margin)."""
    success = np.isinf(first) & np.isfinite(travel)
    if success.any():   # the latest breach of the margin (np.inf: kept), then the shortest travel
        best = np.lexsort((np.where(success, travel, np.inf).ravel(), -np.where(success, breach, -1).ravel()))[0]
    else:
        best = np.argmax(first)
    index = np.unravel_index(best, first.shape)
    decelerations = np.zeros(case.n_learners, int)
    decelerations[case.learners] = index
    return JointPlan(bool(success[index]), decelerations, float(travel[index]), float(first[index]),
                     float(breach[index]))


def search(env, margin=0.0):
    """The best joint plan from env's current state (module docstring: plans, objective); with a
    margin [m], one that keeps it if any does."""
    case = situation(env)
    return choose(case, *predict_many([case], margin)[0])


def first_actions(plan):
    return np.array([plan_action(n, 0) for n in plan.decelerations])


def planner_policy(obs, env):
    """Receding horizon: search the joint plans from the current state, take their first actions."""
    return first_actions(search(env))


def margin_planner_policy(obs, env, margin=MARGIN):
    """planner_policy keeping a gap of `margin` metres between every learner and every other
    vehicle where it can (module docstring: margin): the teacher "planner-margin"."""
    return first_actions(search(env, margin))


def planner_actions(venv, rows, margin=0.0):
    """(len(rows), k): the planner's actions (with a margin [m]: the margin planner's) for rows
    `rows` of a vector_env.VectorIntersectionEnv, their searches batched, each row's what
    planner_policy chooses on the same state."""
    rows = np.asarray(rows, int)
    actions = np.full((len(rows), venv.n_learners), E.ACCELERATE)
    for lo in range(0, len(rows), BATCH):
        cases = situations(venv, rows[lo:lo + BATCH])
        for n, (case, outcome) in enumerate(zip(cases, predict_many(cases, margin))):
            actions[lo + n] = first_actions(choose(case, *outcome))
    return actions


def vector_policy(margin=0.0):
    """planner_actions as policy(obs, venv) -> (B, k) for every running row, e.g.
    vector_env.play(scenarios, k, vector_policy())."""
    def policy(obs, venv):
        actions = np.full((venv.num_envs, venv.n_learners), E.ACCELERATE)
        rows = np.flatnonzero(venv.running)
        actions[rows] = planner_actions(venv, rows, margin)
        return actions
    return policy
