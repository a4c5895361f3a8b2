"""The rule-based reference policy: privileged and centralized, not the paper's method.

It reads every vehicle's highway-env body (route, position, speed), which no MAPS agent sees:
background vehicles go first, learners take turns by how close they are to the intersection
entry, and each accelerates only when its predicted track keeps D_SAFE from everyone before it
(rule_policy's docstring). It is the reference row of `python evaluate.py --rule`, the teacher
of `--imitate --teacher rule` and of QMIXwD's demonstrations, and a column of the generator's
filter table; a cheap reactive rule, no ceiling (docs/scenarios.md).

    from tools import coordination as C, rule
    actions = rule.rule_policy(obs, env)                       # a policy(obs, env) of env.py
    info = C.run_episode(env, rule.rule_policy, scenario)      # one episode of `scenario`
    rule.outcome(info)                                         # "success", "collision" or "timeout"

Needs env.py beside it.
"""
from functools import lru_cache

import numpy as np

import env as E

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


def always_accelerate(obs, env):
    """Every learner accelerates at every decision (a constant policy)."""
    return np.full(env.n_learners, E.ACCELERATE)


def outcome(info):
    return "success" if info["success"] else ("collision" if info["collision"] else "timeout")
