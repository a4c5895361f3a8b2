"""A privileged centralized planner: receding-horizon search over joint open-loop plans (issue 10).

Not the paper's method. It reads every vehicle's simulator state (highway-env bodies), which no
MAPS agent sees, and plans for all learners at once: the reference row of the generalization table,
the teacher of imitation, and (with scenarios.py) the search oracle that decides whether a
configuration is solvable (MAPS §4.2.2).

    import planner
    actions = planner.planner_policy(obs, env)   # same signature as scenarios.rule_policy
    plan = planner.search(env)                   # the best joint plan from env's current state

Plans. Each learner's candidate plans are "decelerate for n decisions, then accelerate until it
has crossed", n = 0..N_DECELERATE (the issue's family); a joint plan picks one per learner (9^k of
them). Re-planned at every decision, the plan's first actions are taken. A plan n > 0 one
decision later is plan n - 1, so a joint plan that succeeds stays available: once the planner
has found a success it keeps one, and each re-plan can only shorten the predicted travel time.

Exact prediction without joint rollouts. In env.py no vehicle reacts to another: learners track
their own target speed, background vehicles hold 20 m/s, each along a fixed route (no IDM).
Until the first collision a vehicle's trajectory therefore depends on its own actions only, and
a joint plan succeeds iff every learner arrives within the step limit and no two vehicles touch
while both are on the road. So each vehicle is simulated alone (a copy of its body, stepped as
IntersectionEnv._simulate steps it) under each of its plans, and each pair of trajectories is
checked with highway-env's own collision test (RoadObject.handle_collisions, as Road.step calls
it): 9 single-vehicle rollouts per learner (sharing their deceleration prefix) and 81 plan pairs
per pair of learners stand for 9^k joint rollouts, with the same floating-point trajectories. One conservative difference: a pair about to touch within
the next 1/15 s ("will intersect") counts as a collision even when the simulator would have
removed an arriving vehicle first. tests/test_planner.py checks the prediction against env.step.

Objective. Among joint plans that succeed, the smallest sum of learner travel times [steps] (ties:
the first in plan order, fewest decelerations for the first learner, then the second, ...); when none succeeds, the one whose first collision comes
latest, so that the next re-plan starts from the most room. Needs env.py beside it.
"""
import copy
from dataclasses import dataclass

import numpy as np

import env as E

N_DECELERATE = 8        # longest deceleration prefix of a plan [decisions] (issue 10: n = 0..8)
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


def corners(position, heading, body):
    """(n, 4, 2) corners of the body's rectangle at n states, as RoadObject.polygon."""
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    x = np.array([-1, -1, 1, 1]) * body.LENGTH / 2
    y = np.array([-1, 1, 1, -1]) * body.WIDTH / 2
    return np.stack([c * x - s * y, s * x + c * y], axis=-1) + position[:, None]


def may_touch(a, b, body_a, body_b):
    """Which of n state pairs highway-env's separating-axis test (utils.are_polygons_intersecting)
    could find intersecting now or within DT (a swept by the relative displacement), widened by
    REACH_SLACK: a vectorized filter, confirmed exactly by contact_table. a, b: (position (n, 2),
    heading (n,), speed (n,))."""
    pa, pb = corners(a[0], a[1], body_a), corners(b[0], b[1], body_b)
    velocity = lambda t: t[2][:, None] * np.stack([np.cos(t[1]), np.sin(t[1])], -1)
    sweep = (velocity(a) - velocity(b)) * DT                        # (n, 2) [m]
    apart = np.zeros(len(sweep), bool)
    for edge in (pa[:, 1] - pa[:, 0], pa[:, 2] - pa[:, 1], pb[:, 1] - pb[:, 0], pb[:, 2] - pb[:, 1]):
        normal = np.stack([-edge[:, 1], edge[:, 0]], -1) / np.linalg.norm(edge, axis=1, keepdims=True)
        on_a, on_b = np.einsum("nck,nk->nc", pa, normal), np.einsum("nck,nk->nc", pb, normal)
        shift = np.einsum("nk,nk->n", sweep, normal)
        low_a, high_a = on_a.min(1) + np.minimum(shift, 0), on_a.max(1) + np.maximum(shift, 0)
        apart |= np.maximum(on_b.min(1) - high_a, low_a - on_b.max(1)) > REACH_SLACK
    return ~apart


def contact_table(tracks_a, tracks_b, body_a, body_b):
    """(len(tracks_a), len(tracks_b)): the first sub-step at which each pair of tracks touches
    (np.inf: never while both are on the road), by highway-env's own test with the vehicle earlier
    on the road (a) checking the later one (b), as Road.step does. Two vectorized filters (the
    spherical pre-check of RoadObject._is_colliding, then may_touch) leave few states for the
    exact RoadObject.handle_collisions on scratch copies of the bodies."""
    length = max(len(t.speed) for t in (*tracks_a, *tracks_b))
    a, b = stack(tracks_a, length), stack(tracks_b, length)
    with np.errstate(invalid="ignore"):     # NaN: one of the two has left the road
        gap = np.linalg.norm(b[0][None] - a[0][:, None], axis=-1)                 # (Pa, Pb, S) [m]
        near = gap <= (body_a.diagonal + body_b.diagonal) / 2 + a[2][:, None] * DT + REACH_SLACK
    i, j, s = np.nonzero(near)                                                     # in (i, j, s) order
    keep = may_touch([x[i, s] for x in a], [x[j, s] for x in b], body_a, body_b)
    table = np.full((len(tracks_a), len(tracks_b)), np.inf)
    scratch_a, scratch_b = clone(body_a), clone(body_b)
    for i, j, s in zip(i[keep], j[keep], s[keep]):
        if table[i, j] < np.inf:
            continue
        for body, x, n in ((scratch_a, a, i), (scratch_b, b, j)):
            body.position, body.heading, body.speed = x[0][n, s], x[1][n, s], x[2][n, s]
            body.crashed, body.impact = False, None
        scratch_a.handle_collisions(scratch_b, DT)
        if scratch_a.crashed or scratch_a.impact is not None:
            table[i, j] = s
    return table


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
            table = contact_table(tracks[u], tracks[w], cars[u].body, cars[w].body)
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
