"""The intersection of env.py stepped as arrays: B episodes in lockstep, bit-identical to highway-env.

    venv = VectorIntersectionEnv(scenarios, n_learners=3, num_envs=256)
    obs, info = venv.reset(seed=0)          # obs["master"]: (B, 20) s^M (Eqs. 2-3); obs["workers"]: (B, k, 4)
    obs, reward, terminated, truncated, info = venv.step(actions)    # actions: (B, k) of {0, 1}
    reward["workers"]   # (B, k) Eq. 7;  reward["master"]: (B,) Eq. 8
    info = play_actions(scenarios, 3, actions)   # B episodes once, fixed actions (B, MAX_STEPS, k)

What it is. env.IntersectionEnv (MAPS §3.3-3.5, §4.2.3) drives five highway-env vehicles as Python
objects, about 2 ms a decision. This module holds the same five vehicles of B episodes as float64
arrays of shape (B, 5, ...) and steps them with the same floating-point operations, in the same
order, as highway-env 1.12.1 does: ControlledVehicle.act (lane following, steering and speed
control), Vehicle.step (the kinematic bicycle model), Road.step's pair loop with
RoadObject.handle_collisions and utils.are_polygons_intersecting, the lanes' local coordinates.
Every position, heading, speed, flag, reward and observation equals env.IntersectionEnv's bit for
bit (tests/test_vector_env.py, benchmarks/vector_exactness.py). env.IntersectionEnv stays the
reference and the renderer; the privileged policies (tools.rule.rule_policy, tools/planner.py)
read highway-env's vehicles, which highway_view rebuilds from a row.

Why bit for bit, not merely close. A nearly stopped car saturates highway-env's steering
controller (its lateral command is divided by the speed), so a one-ulp difference in a sine grows
into metres and can flip an outcome. Exactness therefore rests on the numeric stack too. Where
highway-env calls BLAS (np.dot and np.linalg.norm of 2-vectors, a polygon's rotation matmul),
whose kernels fuse a product into a sum on some CPUs and not on others, this module calls the
same BLAS routine per vehicle (dot, norm, corners), so both round as the machine does; NumPy's own
loops (sin, arctan2, ...) are the same calls in both. check_against_highway plays a few episodes
both ways at start-up and says in one line when this machine's build still differs.

Slots. Row b holds its scenario's vehicles in env.IntersectionEnv's order (env.cars: scenario
order, less the learners k drops), slots 0..4; a scenario with fewer vehicles leaves slots empty
(`present` False). Scenarios of more than five vehicles get as many slots as the largest has,
and s^M holds the first `n_max` of them in Eq. 2's order, as env.IntersectionEnv's does.
Road.step loops over the vehicles on the road in that order, so pair order here is slot order.
Learner i of a row (env.learners[i]) is slot learner_slots[b, i].

Autoreset (gymnasium.vector.AutoresetMode). NEXT_STEP, gymnasium's default: the step after a
row's episode ends resets that row (a scenario drawn from `scenarios` with the env's seeded
generator) instead of stepping it, and returns its first observation with zero reward, not
terminated, not truncated. DISABLED: a finished row stays as it finished (later steps leave it
unchanged, reward zero, neither flag set; `running` says which rows still play) until
`reset(options={"reset_mask": mask, "scenarios": [...]})` restarts the masked rows, each with
the scenario given for it: how a training loop refills finished rows, and how play() plays a
fixed batch of episodes once.
"""
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from highway_env.road.lane import AbstractLane, CircularLane
from highway_env.road.road import Road
from highway_env.vehicle.controller import ControlledVehicle as CV

import env as E

SLOTS = E.N_MAX                       # vehicles per row: 5 in a scenario (§4.2.3); more if a scenario has more
DT = 1.0 / E.SIMULATION_FREQUENCY     # [s] one simulation sub-step, as env.IntersectionEnv._simulate
SUBSTEPS = E.SIMULATION_FREQUENCY // E.POLICY_FREQUENCY
DIAGONAL = np.sqrt(CV.LENGTH ** 2 + CV.WIDTH ** 2)    # [m] RoadObject.diagonal
# a vehicle's rectangle in its own frame, (2, 4) rows x and y, RoadObject.polygon's corner order
CORNERS = np.array([[-CV.LENGTH / 2, -CV.LENGTH / 2, +CV.LENGTH / 2, +CV.LENGTH / 2],
                    [-CV.WIDTH / 2, +CV.WIDTH / 2, +CV.WIDTH / 2, -CV.WIDTH / 2]])

# A route is an (approach, turn); its lanes are route_id * 3 + stage, stage 0 the approach,
# 1 the turn through the intersection, 2 the exit (env.route_for).
ROUTES = [(a, t) for a in E.APPROACHES for t in E.TURNS]
ROUTE_ID = {route: n for n, route in enumerate(ROUTES)}
EXIT_STAGE = 2


@dataclass(frozen=True)
class Lanes:
    """The route lanes' geometry as arrays indexed by lane id, read from highway-env's own lane
    objects (StraightLane: start, direction, lateral direction, heading; CircularLane: center,
    radius, start phase, sense), so every constant is the simulator's float."""
    circular: np.ndarray
    start_x: np.ndarray
    start_y: np.ndarray
    dir_x: np.ndarray
    dir_y: np.ndarray
    lat_x: np.ndarray
    lat_y: np.ndarray
    heading: np.ndarray
    center_x: np.ndarray
    center_y: np.ndarray
    radius: np.ndarray
    start_phase: np.ndarray
    sense: np.ndarray          # CircularLane.direction: +1 clockwise, -1 counter-clockwise
    end: np.ndarray            # AbstractLane.after_end's threshold: length - VEHICLE_LENGTH / 2 [m]


def lane_table():
    """Lanes of the 12 routes' 3 lanes each (shared lanes appear once per route using them)."""
    network = E.intersection_network()
    lanes = [network.get_lane(index) for a, t in ROUTES for index in E.route_for(a, t)]
    straight = lambda f: np.array([0.0 if isinstance(lane, CircularLane) else f(lane) for lane in lanes])
    arc = lambda f: np.array([f(lane) if isinstance(lane, CircularLane) else 0.0 for lane in lanes], float)
    return Lanes(circular=np.array([isinstance(lane, CircularLane) for lane in lanes]),
                 start_x=straight(lambda l: l.start[0]), start_y=straight(lambda l: l.start[1]),
                 dir_x=straight(lambda l: l.direction[0]), dir_y=straight(lambda l: l.direction[1]),
                 lat_x=straight(lambda l: l.direction_lateral[0]), lat_y=straight(lambda l: l.direction_lateral[1]),
                 heading=straight(lambda l: l.heading),
                 center_x=arc(lambda l: l.center[0]), center_y=arc(lambda l: l.center[1]),
                 radius=arc(lambda l: l.radius), start_phase=arc(lambda l: l.start_phase),
                 sense=arc(lambda l: l.direction),
                 end=np.array([lane.length - AbstractLane.VEHICLE_LENGTH / 2 for lane in lanes]))


LANES = lane_table()


# --- lanes (highway_env.road.lane) ------------------------------------------------------------------
def pairs_of(x, y, shape):
    """(..., 2) float64: the 2-vectors (x, y), broadcast to `shape`."""
    v = np.empty((*shape, 2))
    v[..., 0], v[..., 1] = x, y
    return v


def dot(ax, ay, bx, by):
    """np.dot of the 2-vectors (ax, ay) and (bx, by), elementwise over arrays that broadcast, rounded
    as this machine's np.dot rounds it. highway-env takes np.dot and np.linalg.norm (the square root
    of a vector's dot with itself) of 2-vectors, which call BLAS's ddot, and ddot's kernel fuses the
    second product into the sum (one rounding, an FMA) on some CPUs and not on others; np.vecdot
    calls the same kernel for every pair, so the two sims round alike on any machine."""
    shape = np.broadcast_shapes(np.shape(ax), np.shape(ay), np.shape(bx), np.shape(by))
    return np.vecdot(pairs_of(ax, ay, shape), pairs_of(bx, by, shape))


def norm(x, y):
    """np.linalg.norm of the 2-vectors (x, y), elementwise: the square root of dot((x, y), (x, y))."""
    v = pairs_of(x, y, np.broadcast_shapes(np.shape(x), np.shape(y)))
    return np.sqrt(np.vecdot(v, v))


def wrap_to_pi(x):
    """utils.wrap_to_pi: ((x + pi) mod 2 pi) - pi, NumPy's floored remainder as in highway-env."""
    return np.remainder(x + np.pi, 2 * np.pi) - np.pi


def local_coordinates(lane, x, y):
    """(longitudinal, lateral) [m] of positions (x, y) on lanes `lane` (1-D arrays alike):
    StraightLane.local_coordinates, and CircularLane's for the vehicles on a turn."""
    L = LANES
    dx, dy = x - L.start_x[lane], y - L.start_y[lane]
    longitudinal = dot(dx, dy, L.dir_x[lane], L.dir_y[lane])
    lateral = dot(dx, dy, L.lat_x[lane], L.lat_y[lane])
    on_arc = np.flatnonzero(L.circular[lane])
    if len(on_arc):
        arc = lane[on_arc]
        cx, cy = x[on_arc] - L.center_x[arc], y[on_arc] - L.center_y[arc]
        phase = L.start_phase[arc]
        phi = phase + wrap_to_pi(np.arctan2(cy, cx) - phase)   # kept as highway-env writes it: the
        r = norm(cx, cy)                                            # rounding of (phi - phase) matters
        longitudinal[on_arc] = (L.sense[arc] * (phi - phase)) * L.radius[arc]
        lateral[on_arc] = L.sense[arc] * (L.radius[arc] - r)
    return longitudinal, lateral


def heading_at(lane, longitudinal):
    """The lane's heading [rad] at a longitudinal coordinate: StraightLane's constant, or
    CircularLane.heading_at, phi + sense pi / 2 with phi = sense s / radius + start phase."""
    L = LANES
    heading = L.heading[lane]
    on_arc = np.flatnonzero(L.circular[lane])
    if len(on_arc):
        arc = lane[on_arc]
        phi = L.sense[arc] * longitudinal[on_arc] / L.radius[arc] + L.start_phase[arc]
        heading[on_arc] = phi + np.pi / 2 * L.sense[arc]
    return heading


def not_zero(x, eps=1e-2):
    """utils.not_zero: x, or +-eps where |x| <= eps (the controller divides by the speed)."""
    return np.where(np.abs(x) > eps, x, np.where(x >= 0, eps, -eps))


# --- one sub-step of one vehicle: ControlledVehicle.act, then Vehicle.step -----------------------------
def act(lane, x, y, heading, speed, target_speed):
    """ControlledVehicle.act without a high-level action: follow_road, then steering_control and
    speed_control. Returns (lane, steering [rad], acceleration [m/s^2]) for 1-D vehicle arrays.

    follow_road tests the end of the current lane at the position before this sub-step's
    integration and switches to the route's next lane (the routes' roads have one lane each, so
    RoadNetwork.next_lane is the route's next entry); the steering then reads the new lane in the
    same call. (A car at the end of its exit lane would be sent onto the next approach, a U-turn;
    none gets there: env.py removes it 25 m along the exit lane.)"""
    longitudinal, lateral = local_coordinates(lane, x, y)
    switch = np.flatnonzero(longitudinal > LANES.end[lane])
    if len(switch):
        lane = lane.copy()
        lane[switch] += 1
        longitudinal[switch], lateral[switch] = local_coordinates(lane[switch], x[switch], y[switch])
    # steering_control: lateral position -> lateral speed -> heading -> heading rate -> steering
    future_heading = heading_at(lane, longitudinal + speed * CV.TAU_PURSUIT)
    lateral_speed_command = -CV.KP_LATERAL * lateral
    speed_nz = not_zero(speed)
    heading_command = np.arcsin(np.clip(lateral_speed_command / speed_nz, -1, 1))
    heading_ref = future_heading + np.clip(heading_command, -np.pi / 4, np.pi / 4)
    heading_rate_command = CV.KP_HEADING * wrap_to_pi(heading_ref - heading)
    slip_angle = np.arcsin(np.clip(CV.LENGTH / 2 / speed_nz * heading_rate_command, -1, 1))
    steering = np.clip(np.arctan(2 * np.tan(slip_angle)), -CV.MAX_STEERING_ANGLE, CV.MAX_STEERING_ANGLE)
    acceleration = CV.KP_A * (target_speed - speed)                  # speed_control
    return lane, steering, acceleration


def integrate(x, y, heading, speed, steering, acceleration, crashed, impact, impact_x, impact_y):
    """Vehicle.step(DT) for 1-D vehicle arrays: clip_actions, then the kinematic bicycle model.

    clip_actions reads `crashed` as it was before this sub-step: a crashed car brakes to a stop
    with straight wheels. A pending impact (set by the previous sub-step's collision check)
    is added to the position after the motion, and only then makes the car crashed.
    Returns (x, y, heading, speed, crashed, impact): the inputs are not modified."""
    steering = np.where(crashed, 0.0, steering)
    acceleration = np.where(crashed, -1.0 * speed, acceleration)
    acceleration = np.where(speed > CV.MAX_SPEED, np.minimum(acceleration, 1.0 * (CV.MAX_SPEED - speed)),
                            np.where(speed < CV.MIN_SPEED, np.maximum(acceleration, 1.0 * (CV.MIN_SPEED - speed)),
                                     acceleration))
    beta = np.arctan(1 / 2 * np.tan(steering))                       # slip angle at the centre
    course = heading + beta
    x = x + speed * np.cos(course) * DT
    y = y + speed * np.sin(course) * DT
    x, y = np.where(impact, x + impact_x, x), np.where(impact, y + impact_y, y)
    heading = heading + speed * np.sin(beta) / (CV.LENGTH / 2) * DT
    speed = speed + acceleration * DT
    return x, y, heading, speed, crashed | impact, np.zeros_like(impact)


# --- collisions: Road.step's pair loop, RoadObject.handle_collisions ---------------------------------
def corners(x, y, heading):
    """(n, 4) corner x and y of the vehicles' rectangles: RoadObject.polygon (rotation @ points,
    then + position), without its closing fifth point."""
    c, s = np.cos(heading), np.sin(heading)
    rotation = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)        # (n, 2, 2), a matmul each:
    points = rotation @ CORNERS                                                   # BLAS rounds as for one
    return points[:, 0] + x[:, None], points[:, 1] + y[:, None]


EDGE_START = np.arange(8)                                # the 4 edges of a, then the 4 of b,
EDGE_END = np.array([1, 2, 3, 0, 5, 6, 7, 4])             # in utils.are_polygons_intersecting's order


def are_polygons_intersecting(a, b, displacement_a, displacement_b):
    """utils.are_polygons_intersecting for n pairs of rectangles at once: separating axes along
    the normals of the 4 edges of a then of b, a's interval swept by the relative displacement.

    a, b: (corner x (n, 4), corner y (n, 4)); displacements: (dx (n,), dy (n,)) [m].
    Returns (intersecting (n,), will_intersect (n,), translation x, translation y (n,)).
    highway-env stops at the first axis that separates both now and after the sweep; when
    will_intersect holds no axis did, so every axis counted, and the translation is the least
    overlap |distance| (ties: the first axis) along the normal that points from b to a. All 8
    axes are computed at once here, each with highway-env's own operations."""
    (ax, ay), (bx, by) = a, b
    px, py = np.concatenate([ax, bx], 1), np.concatenate([ay, by], 1)            # (n, 8)
    p1x, p1y, p2x, p2y = px[:, EDGE_START], py[:, EDGE_START], px[:, EDGE_END], py[:, EDGE_END]
    nx, ny = -p2y + p1y, p2x - p1x                                               # (n, 8) edge normals
    length = norm(nx, ny)
    nx, ny = nx / length, ny / length
    on_a = dot(ax[:, None, :], ay[:, None, :], nx[..., None], ny[..., None])     # (n, 8, 4) projections
    on_b = dot(bx[:, None, :], by[:, None, :], nx[..., None], ny[..., None])
    min_a, max_a, min_b, max_b = on_a.min(2), on_a.max(2), on_b.min(2), on_b.max(2)
    intersecting = ~(interval_distance(min_a, max_a, min_b, max_b) > 0).any(1)
    dvx, dvy = displacement_a[0] - displacement_b[0], displacement_a[1] - displacement_b[1]
    velocity_projection = dot(nx, ny, dvx[:, None], dvy[:, None])
    swept = velocity_projection < 0
    min_a, max_a = np.where(swept, min_a + velocity_projection, min_a), np.where(swept, max_a, max_a + velocity_projection)
    distance = interval_distance(min_a, max_a, min_b, max_b)
    will_intersect = ~(distance > 0).any(1)
    rows = np.arange(len(ax))
    axis = np.abs(distance).argmin(1)                     # the first least overlap
    best, nx, ny = np.abs(distance)[rows, axis], nx[rows, axis], ny[rows, axis]
    center_x = (((ax[:, 0] + ax[:, 1]) + ax[:, 2]) + ax[:, 3]) / 4 - (((bx[:, 0] + bx[:, 1]) + bx[:, 2]) + bx[:, 3]) / 4
    center_y = (((ay[:, 0] + ay[:, 1]) + ay[:, 2]) + ay[:, 3]) / 4 - (((by[:, 0] + by[:, 1]) + by[:, 2]) + by[:, 3]) / 4
    sign = np.where(dot(center_x, center_y, nx, ny) > 0, 1.0, -1.0)              # d.dot(normal) > 0
    return intersecting, will_intersect, best * (sign * nx), best * (sign * ny)


def interval_distance(min_a, max_a, min_b, max_b):
    """utils.interval_distance: the gap between [min_a, max_a] and [min_b, max_b] (< 0: overlap)."""
    return np.where(min_a < min_b, min_b - max_a, min_a - max_b)


def collision_test(a, b):
    """RoadObject._is_colliding(a, b, DT) for n pairs of vehicles at once, a the first of each
    pair in Road.step's loop order. a, b: (x, y, heading, speed), each (n,). Returns
    (intersecting, will_intersect, translation x, translation y), each (n,).

    The spherical pre-check uses a's speed only (highway-env's); only the pairs it passes get
    the exact polygon test. A NaN state (a vehicle off the road) never collides."""
    (xa, ya, ha, va), (xb, yb, hb, vb) = a, b
    gap_x, gap_y = xb - xa, yb - ya
    with np.errstate(invalid="ignore"):
        near = np.flatnonzero(norm(gap_x, gap_y) <= (DIAGONAL + DIAGONAL) / 2 + va * DT)
    hit, will, tx, ty = np.zeros(len(xa), bool), np.zeros(len(xa), bool), np.zeros(len(xa)), np.zeros(len(xa))
    if len(near):
        xa, ya, ha, va, xb, yb, hb, vb = (v[near] for v in (xa, ya, ha, va, xb, yb, hb, vb))
        hit[near], will[near], tx[near], ty[near] = are_polygons_intersecting(
            corners(xa, ya, ha), corners(xb, yb, hb),
            (va * np.cos(ha) * DT, va * np.sin(ha) * DT), (vb * np.cos(hb) * DT, vb * np.sin(hb) * DT))
    return hit, will, tx, ty


def handle_collisions(first, second, x, y, heading, speed, crashed, impact, impact_x, impact_y):
    """Road.step's collision loop over pairs of vehicles (indices into the 1-D vehicle arrays;
    pairs of one row in loop order, rows concatenated), updating crashed and the impacts in place.

    A pair that will intersect within DT sets an impact on both, half the translation each, to
    be added at the next Vehicle.step, and later pairs overwrite earlier impacts (so they are
    applied in loop order); a pair that intersects now makes both crashed at once."""
    if not len(first):
        return
    state = lambda v: (x[v], y[v], heading[v], speed[v])
    hit, will, tx, ty = collision_test(state(first), state(second))
    crashed[first[hit]] = crashed[second[hit]] = True
    will = np.flatnonzero(will)
    if len(will):    # each vehicle keeps the impact of its last pair in loop order
        vehicle = np.concatenate([first[will], second[will]])
        order = np.argsort(np.concatenate([will, will]), kind="stable")
        vehicle = vehicle[order]
        dx, dy = np.concatenate([tx[will] / 2, -tx[will] / 2])[order], np.concatenate([ty[will] / 2, -ty[will] / 2])[order]
        _, last = np.unique(vehicle[::-1], return_index=True)
        last = len(vehicle) - 1 - last
        impact[vehicle[last]] = True
        impact_x[vehicle[last]], impact_y[vehicle[last]] = dx[last], dy[last]


def simulate(lane, x, y, heading, speed, target_speed, crashed, impact, impact_x, impact_y, first, second,
             record=None):
    """One decision period (env.IntersectionEnv._simulate): SUBSTEPS times Road.act (every
    vehicle's act) then Road.step (every vehicle's step, then the pair loop), for the 1-D
    arrays of the vehicles on the road. Returns the new (lane, x, y, heading, speed, crashed,
    impact, impact_x, impact_y). `record`, a list, gets (x, y, heading, speed) after each sub-step."""
    crashed, impact, impact_x, impact_y = crashed.copy(), impact.copy(), impact_x.copy(), impact_y.copy()
    for _ in range(SUBSTEPS):
        lane, steering, acceleration = act(lane, x, y, heading, speed, target_speed)
        x, y, heading, speed, crashed, applied = integrate(x, y, heading, speed, steering, acceleration,
                                                           crashed, impact, impact_x, impact_y)
        impact = applied
        handle_collisions(first, second, x, y, heading, speed, crashed, impact, impact_x, impact_y)
        if record is not None:
            record.append((x, y, heading, speed))
    return lane, x, y, heading, speed, crashed, impact, impact_x, impact_y


# --- a scenario as a row ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Row:
    """A scenario placed for k learners, as env.IntersectionEnv.reset places it (slot order)."""
    present: np.ndarray       # (SLOTS,) bool
    learner: np.ndarray       # (SLOTS,) bool
    turn: np.ndarray          # (SLOTS,) index into TURNS
    lane: np.ndarray          # (SLOTS,) lane id of the route's first lane
    x: np.ndarray             # (SLOTS,) [m]
    y: np.ndarray
    heading: np.ndarray       # (SLOTS,) [rad]
    learner_slots: np.ndarray   # (k,) the slot of env.learners[i]


@lru_cache(maxsize=4096)
def place(scenario, n_learners, slots=SLOTS):
    """The Row of a scenario in `slots` slots: env.IntersectionEnv._place's positions, on
    highway-env's own lanes."""
    chosen = E.select_learners(scenario.vehicles, n_learners)
    if len(chosen) > slots:
        raise ValueError(f"scenario {scenario.name!r}: at most {slots} vehicles, has {len(chosen)}")
    row = {k: np.zeros(slots, t) for k, t in (("present", bool), ("learner", bool), ("turn", int), ("lane", int),
                                              ("x", float), ("y", float), ("heading", float))}
    network = E.intersection_network()
    for slot, (vehicle, learner) in enumerate(chosen):
        lane = network.get_lane(E.route_for(vehicle.approach, vehicle.turn)[0])
        s = lane.length - vehicle.distance
        row["x"][slot], row["y"][slot] = lane.position(s, 0)
        row["heading"][slot] = lane.heading_at(s)
        row["present"][slot], row["learner"][slot] = True, learner
        row["turn"][slot] = E.TURNS.index(vehicle.turn)
        row["lane"][slot] = 3 * ROUTE_ID[(vehicle.approach, vehicle.turn)]
    return Row(**row, learner_slots=np.flatnonzero(row["learner"]))


# --- the vector env --------------------------------------------------------------------------------
class VectorIntersectionEnv:
    """B = num_envs episodes of env.IntersectionEnv in lockstep (module docstring).

    Args:
        scenarios: the scenarios reset() draws from (uniformly, with the env's seeded generator)
            for rows it is not given one for.
        n_learners: k, the Workers' vehicles in every row (1..5).
        num_envs: B, the rows.
        master_reward: "min" (Eq. 8) or "mean" (the ablation of §3.5.2).
        autoreset_mode: AutoresetMode.NEXT_STEP (default) or AutoresetMode.DISABLED (module docstring).

    State, NumPy arrays of rows x slots (B, 5; more for scenarios of more vehicles): x, y [m],
    heading [rad], speed, target_speed [m/s], lane (lane id: route * 3 + stage), present,
    learner, on_road, arrived, crashed, impact (an impact is pending; impact_x, impact_y [m]),
    travel_time [decisions]; per row (B,):
    steps, episode_reward, episode_master_reward, running, scenario (names), and learner_slots
    (B, k).
    """

    features = E.N_KINEMATICS    # observed per vehicle (_features), as env.IntersectionEnv

    def __init__(self, scenarios, n_learners=3, num_envs=1, master_reward="min", autoreset_mode=AutoresetMode.NEXT_STEP):
        if master_reward not in ("min", "mean"):
            raise ValueError(f"master_reward must be 'min' or 'mean', got {master_reward!r}")
        if not 1 <= n_learners <= E.N_MAX:
            raise ValueError(f"n_learners must be in 1..{E.N_MAX}, got {n_learners}")
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"autoreset_mode must be AutoresetMode.NEXT_STEP or DISABLED, got {autoreset_mode!r}")
        self.scenarios = list(scenarios)
        if not self.scenarios:
            raise ValueError("no scenarios given")
        self.n_max = self.master_slots(self.scenarios)
        self.slots = max([self.n_max] + [len(s.vehicles) for s in self.scenarios])
        self.pairs = np.stack(np.triu_indices(self.slots, 1), -1)     # (slots choose 2, 2), Road.step's order
        for scenario in self.scenarios:
            place(scenario, n_learners, self.slots)   # raises now for a scenario with fewer than k vehicles
        self.n_learners, self.num_envs = n_learners, num_envs
        self.master_reward, self.autoreset_mode = master_reward, autoreset_mode
        self.metadata = {"autoreset_mode": autoreset_mode}
        self.np_random, _ = seeding.np_random()
        shape = (num_envs, self.slots)
        for name, kind in (("x", float), ("y", float), ("heading", float), ("speed", float),
                           ("target_speed", float), ("impact_x", float), ("impact_y", float), ("lane", int),
                           ("turn", int), ("travel_time", int), ("present", bool), ("learner", bool),
                           ("arrived", bool), ("crashed", bool), ("impact", bool)):
            setattr(self, name, np.zeros(shape, kind))
        self.learner_slots = np.zeros((num_envs, n_learners), int)
        self.active = np.zeros((num_envs, n_learners), bool)    # W_active of each row's last step
        self.steps = np.zeros(num_envs, int)
        self.episode_reward, self.episode_master_reward = np.zeros(num_envs), np.zeros(num_envs)
        self.running = np.zeros(num_envs, bool)
        self.scenario = np.full(num_envs, None, object)
        self._autoreset = np.zeros(num_envs, bool)      # NEXT_STEP: rows to reset at the next step

    def master_slots(self, scenarios):
        """How many vehicles s^M holds: N_MAX, the paper's cap (Eq. 3), as env.IntersectionEnv's."""
        return E.N_MAX

    @property
    def on_road(self):
        return self.present & ~self.arrived

    @property
    def position(self):
        """(B, 5, 2) [m], as a highway-env body's position."""
        return np.stack([self.x, self.y], -1)

    # --- reset: place the scenarios' vehicles (§4.2.3) -------------------------------------------
    def reset(self, *, seed=None, options=None):
        """Reset every row, or the rows of options["reset_mask"] (B,) bool. options["scenarios"]:
        the scenarios of the rows reset (one per row, in row order); rows without one draw from
        `scenarios` with the generator seeded by `seed` (env.IntersectionEnv.reset's draw).
        Returns (obs, info) of all rows."""
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        options = options or {}
        mask = np.asarray(options.get("reset_mask", np.ones(self.num_envs, bool)))
        if mask.shape != (self.num_envs,) or mask.dtype != bool:
            raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},), got {mask.dtype} {mask.shape}")
        rows = np.flatnonzero(mask)
        scenarios = options.get("scenarios")
        if scenarios is not None and len(scenarios) != len(rows):
            raise ValueError(f"expected {len(rows)} scenarios (one per row reset), got {len(scenarios)}")
        self._reset_rows(rows, scenarios)
        return self._observe(), self._info()

    def _reset_rows(self, rows, scenarios=None):
        if scenarios is None:
            scenarios = [self.scenarios[int(self.np_random.integers(len(self.scenarios)))] for _ in rows]
        for b, scenario in zip(rows, scenarios):
            row = place(scenario, self.n_learners, self.slots)
            for name in ("present", "learner", "turn", "lane", "x", "y", "heading", "learner_slots"):
                getattr(self, name)[b] = getattr(row, name)
            self.scenario[b] = scenario.name
        for name in ("speed", "target_speed"):
            getattr(self, name)[rows] = E.INITIAL_SPEED
        for name in ("travel_time", "arrived", "crashed", "impact", "impact_x", "impact_y", "active", "steps",
                     "episode_reward", "episode_master_reward", "_autoreset"):
            getattr(self, name)[rows] = 0
        self.running[rows] = True

    # --- step: Eq. 6 actions at 1 Hz, 15 Hz simulation ---------------------------------------------
    def step(self, actions):
        """Step every running row with actions (B, k) of {DECELERATE, ACCELERATE} (rows that are
        reset or finished ignore theirs). Returns (obs, reward, terminated, truncated, info), each
        row as env.IntersectionEnv.step gives it: reward {"workers": (B, k), "master": (B,)}."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, self.n_learners):
            raise ValueError(f"expected actions of shape ({self.num_envs}, {self.n_learners}), got {actions.shape}")
        if not np.isin(actions, (E.DECELERATE, E.ACCELERATE)).all():
            raise ValueError(f"actions must be {E.DECELERATE} (decelerate) or {E.ACCELERATE} (accelerate)")
        reset_now = self._autoreset.copy()
        rows = np.flatnonzero(self.running & ~reset_now)
        worker_rewards = np.zeros((self.num_envs, self.n_learners))
        master_rewards = np.zeros(self.num_envs)
        terminated, truncated = np.zeros(self.num_envs, bool), np.zeros(self.num_envs, bool)
        if len(rows):
            w, m, terminated[rows], truncated[rows] = self._step_rows(rows, actions[rows])
            worker_rewards[rows], master_rewards[rows] = w, m
        if reset_now.any():
            self._reset_rows(np.flatnonzero(reset_now))
        done = terminated | truncated
        self.running[done] = False
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = done
        return self._observe(), {"workers": worker_rewards, "master": master_rewards}, terminated, truncated, self._info()

    def _step_rows(self, rows, actions):
        """env.IntersectionEnv.step for the rows `rows` with their actions (R, k)."""
        slots = self.learner_slots[rows]                                     # (R, k)
        active = self.on_road[rows[:, None], slots]                          # W_active(t) of Eq. 8
        delta = np.where(actions == E.ACCELERATE, E.DELTA_SPEED, -E.DELTA_SPEED)
        target = self.target_speed[rows[:, None], slots]
        self.target_speed[rows[:, None], slots] = np.where(active, np.clip(target + delta, *E.SPEED_RANGE), target)
        self.active[rows] = active

        # the vehicles on the road, flattened in (row, slot) order, and their pairs in loop order
        on_road = self.on_road[rows]                                         # (R, 5)
        flat = rows[:, None] * self.slots + np.arange(self.slots)            # (R, 5) into (B * 5)
        index = np.full(on_road.shape, -1)
        index[on_road] = np.arange(on_road.sum())
        pair_first, pair_second = index[:, self.pairs[:, 0]], index[:, self.pairs[:, 1]]   # (R, 10)
        both = (pair_first >= 0) & (pair_second >= 0)
        vehicles = flat[on_road]
        state = [getattr(self, name).reshape(-1)[vehicles] for name in
                 ("lane", "x", "y", "heading", "speed", "target_speed", "crashed", "impact", "impact_x", "impact_y")]
        new = simulate(*state, pair_first[both], pair_second[both])
        for name, value in zip(("lane", "x", "y", "heading", "speed", "crashed", "impact", "impact_x", "impact_y"), new):
            getattr(self, name).reshape(-1)[vehicles] = value
        self.steps[rows] += 1

        self.travel_time[rows] += on_road
        crashed = self.crashed[rows]
        crashed_any = (on_road & crashed).any(1)
        self.arrived[rows] |= on_road & ~crashed & self._has_arrived(rows)   # they leave the road (env.py)
        arrived = self.arrived[rows[:, None], slots]
        learner_crashed = crashed[np.arange(len(rows))[:, None], slots]
        worker = np.where(active, np.where(learner_crashed, -E.R_COLLISION,
                                           np.where(arrived, E.R_SUCCESS, -E.R_STEP)), 0.0)   # Eq. 7
        terminated = crashed_any | ~(self.on_road[rows[:, None], slots]).any(1)          # §3.5.3 (i), (ii)
        truncated = ~terminated & (self.steps[rows] >= E.MAX_STEPS)                      # §3.5.3 (iii)
        master = self._master_reward(worker, active)
        self.episode_reward[rows] += worker.sum(1)
        self.episode_master_reward[rows] += master
        return worker, master, terminated, truncated

    def _has_arrived(self, rows):
        """(R, 5): on the exit lane and ARRIVAL_DISTANCE along it (env.Car.has_arrived)."""
        lane = self.lane[rows]
        longitudinal, _ = local_coordinates(lane.reshape(-1), self.x[rows].reshape(-1), self.y[rows].reshape(-1))
        return (lane % 3 == EXIT_STAGE) & (longitudinal.reshape(lane.shape) >= E.ARRIVAL_DISTANCE)

    def _master_reward(self, worker_rewards, active):
        """R^M (Eq. 8 / eq:master_reward): the min of the active Workers' rewards, 0 when none is
        active; or their mean. (R, k) -> (R,)."""
        any_active = active.any(1)
        if self.master_reward == "min":
            reward = np.where(active, worker_rewards, np.inf).min(1)
        else:   # the active rewards summed in learner order, as NumPy sums a short 1-D array
            reward = np.where(active, worker_rewards, 0.0).sum(1) / np.maximum(active.sum(1), 1)
        return np.where(any_active, reward, 0.0)

    # --- observations: Eqs. 2-4 ------------------------------------------------------------------
    def _features(self):
        """(B, 5, f) every slot's observed features (env.IntersectionEnv.features_of)."""
        vx, vy = self.speed * np.cos(self.heading), self.speed * np.sin(self.heading)
        kinematics = [self.x / E.POSITION_SCALE, self.y / E.POSITION_SCALE, vx / E.VELOCITY_SCALE, vy / E.VELOCITY_SCALE]
        return np.stack(kinematics, -1)

    def _observe(self):
        """s^M (Eqs. 2-3): each row's vehicles on the road by approach N, E, S, W, then nearest to
        the centre (a stable sort, as Python's), zero-padded; s^{W_i} (Eq. 4, without z): each
        learner's own features, zeros once it has left the road. float32, as env.py's."""
        on_road = self.on_road
        approach = np.where(on_road, self.lane // (3 * len(E.TURNS)), len(E.APPROACHES))  # off the road: last
        distance = norm(self.x, self.y)                                                    # np.linalg.norm
        order = np.lexsort((distance, approach), axis=-1)[:, :self.n_max]                 # (B, n_max)
        features = np.where(on_road[..., None], self._features(), 0.0)
        b = np.arange(self.num_envs)[:, None]
        master = features[b, order].reshape(self.num_envs, -1).astype(np.float32)
        workers = features[b, self.learner_slots].astype(np.float32)
        return {"master": master, "workers": workers}

    def _info(self):
        """env.IntersectionEnv._info of every row, as arrays: (B,) or (B, k)."""
        slots = self.learner_slots
        b = np.arange(self.num_envs)[:, None]
        arrived, crashed = self.arrived[b, slots], self.crashed[b, slots]
        collision = (self.present & self.crashed).any(1)
        return {"scenario": self.scenario.copy(), "active": self.active.copy(), "arrived": arrived,
                "crashed": crashed, "collision": collision, "success": arrived.all(1) & ~collision,
                "travel_time": self.travel_time[b, slots], "target_speed": self.target_speed[b, slots],
                "steps": self.steps.copy(), "episode_reward": self.episode_reward.copy(),
                "episode_master_reward": self.episode_master_reward.copy()}


# --- playing a fixed batch of episodes once ---------------------------------------------------------
def play(scenarios, n_learners, policy, draws=None, seed=None, venv_class=None, **env_kwargs):
    """One episode of each scenario (row b plays scenarios[b]), or with draws=n, n episodes whose
    scenarios are drawn uniformly from `scenarios` with `seed`, in the order env.IntersectionEnv's
    reset(seed=seed) then reset() draws them; all in lockstep, to their ends, with
    `policy(obs, venv) -> (B, k) actions`, on a VectorIntersectionEnv (or `venv_class`, a
    subclass). Returns the final info of every row (as arrays)."""
    rows = len(scenarios) if draws is None else draws
    venv = (venv_class or VectorIntersectionEnv)(scenarios, n_learners, rows, autoreset_mode=AutoresetMode.DISABLED,
                                                 **env_kwargs)
    obs, info = venv.reset(seed=seed, options=None if draws else {"scenarios": scenarios})
    while venv.running.any():
        obs, _, _, _, info = venv.step(policy(obs, venv))
    return info


def play_actions(scenarios, n_learners, actions, **env_kwargs):
    """play() with fixed actions: row b takes actions[b, t] (k,) at its t-th decision.
    actions: (B, MAX_STEPS, k) of {DECELERATE, ACCELERATE}. Returns the final info of every row."""
    actions = np.asarray(actions)
    if actions.shape != (len(scenarios), E.MAX_STEPS, n_learners):
        raise ValueError(f"expected actions of shape ({len(scenarios)}, {E.MAX_STEPS}, {n_learners}), got {actions.shape}")
    b = np.arange(len(scenarios))
    return play(scenarios, n_learners, lambda obs, venv: actions[b, np.minimum(venv.steps, E.MAX_STEPS - 1)],
                **env_kwargs)


def row_by_row(policy, view=None):
    """policy(obs, venv) -> (B, k) from a one-episode policy(obs, env) -> (k,): each running row
    decides alone, in the shapes env.IntersectionEnv gives. A policy that reads only its
    observation (MAPS, the baselines) gets env None; one that reads highway-env's vehicles (the
    privileged ones: tools.rule.rule_policy, tools.planner.planner_policy) gets view=highway_view, the
    row as it would be on env.IntersectionEnv. A batched forward pass of the same networks rounds
    differently (torch picks other kernels for other batch sizes: one-ulp differences), which
    could flip a near-tie argmax; row by row the actions are highway-env's exactly."""
    def batched(obs, venv):
        actions = np.zeros((venv.num_envs, venv.n_learners), int)
        for b in np.flatnonzero(venv.running):
            actions[b] = policy({key: value[b] for key, value in obs.items()}, view and view(venv, b))
        return actions
    return batched


# --- vehicles alone: tracks and their pairwise collisions ---------------------------------------------
# In env.py no vehicle reacts to another, so until the first impact each vehicle's trajectory
# depends on its own actions only: an episode's outcome follows from each vehicle driven alone
# and highway-env's collision test on each pair of those tracks (tools/planner.py's argument).
@dataclass
class Tracks:
    """N vehicles each driven alone: the state after every simulation sub-step while on the road
    (NaN after), and the decision at whose end each crossed (0: not within its actions)."""
    x: np.ndarray            # (N, S) [m], S = decisions * SUBSTEPS
    y: np.ndarray
    heading: np.ndarray      # (N, S) [rad]
    speed: np.ndarray        # (N, S) [m/s]
    arrival: np.ndarray      # (N,) 1-based decision, 0 if it has not crossed

    def take(self, index):
        """The tracks `index` (an index array), e.g. to line up pairs for pair_crash."""
        return Tracks(self.x[index], self.y[index], self.heading[index], self.speed[index], self.arrival[index])


def initial_state(scenario, n_learners):
    """The vehicles of a scenario at reset (env.IntersectionEnv.reset), slot by slot:
    {"lane", "x", "y", "heading", "speed", "target_speed", "learner"} of shape (n,), the
    start of drive_alone; n the vehicles taking part for k = n_learners."""
    row = place(scenario, n_learners, max(SLOTS, len(scenario.vehicles)))
    n = int(row.present.sum())
    return {"lane": row.lane[:n], "x": row.x[:n], "y": row.y[:n], "heading": row.heading[:n],
            "speed": np.full(n, E.INITIAL_SPEED), "target_speed": np.full(n, E.INITIAL_SPEED),
            "learner": row.learner[:n]}


def drive_alone(start, actions):
    """Drive N vehicles, each alone on the road, from `start` (initial_state's keys, each (N,))
    with actions (N, T): DECELERATE, ACCELERATE, or -1 to keep the target speed (background
    traffic), one per decision, as env.IntersectionEnv.step applies them; a vehicle leaves the
    road at the end of the decision at which it has crossed. Returns Tracks over T decisions.
    start may also hold "crashed", "impact", "impact_x", "impact_y" (each (N,); default: none), a
    vehicle caught mid-episode with a pending impact: it is applied at the first sub-step, as
    Vehicle.step applies it, and the vehicle brakes from then on."""
    actions = np.asarray(actions)
    n, decisions = actions.shape
    lane, x, y, heading, speed, target = (np.array(start[k], dtype=float if k != "lane" else int)
                                          for k in ("lane", "x", "y", "heading", "speed", "target_speed"))
    crashed, impact = (np.array(start.get(k, np.zeros(n, bool)), bool) for k in ("crashed", "impact"))
    impact_x, impact_y = (np.array(start.get(k, np.zeros(n)), float) for k in ("impact_x", "impact_y"))
    out = {k: np.full((n, decisions * SUBSTEPS), np.nan) for k in ("x", "y", "heading", "speed")}
    arrival = np.zeros(n, int)
    none = np.zeros(0, int)
    for t in range(decisions):
        on = np.flatnonzero(arrival == 0)
        if not len(on):
            break
        act_now = on[actions[on, t] >= 0]
        delta = np.where(actions[act_now, t] == E.ACCELERATE, E.DELTA_SPEED, -E.DELTA_SPEED)
        target[act_now] = np.clip(target[act_now] + delta, *E.SPEED_RANGE)
        record = []
        (lane[on], x[on], y[on], heading[on], speed[on], crashed[on], impact[on], impact_x[on],
         impact_y[on]) = simulate(lane[on], x[on], y[on], heading[on], speed[on], target[on], crashed[on], impact[on],
                                  impact_x[on], impact_y[on], none, none, record)
        for sub, state in enumerate(record):
            for key, value in zip(("x", "y", "heading", "speed"), state):
                out[key][on, t * SUBSTEPS + sub] = value
        longitudinal, _ = local_coordinates(lane[on], x[on], y[on])
        crossed = (lane[on] % 3 == EXIT_STAGE) & (longitudinal >= E.ARRIVAL_DISTANCE)
        arrival[on[crossed]] = t + 1
    return Tracks(**out, arrival=arrival)


def pair_crash(a, b):
    """The decision (1-based) at which two vehicles, driven alone along tracks a and b (lined up,
    N pairs; a the vehicle earlier in env.IntersectionEnv's car order, as Road.step pairs them),
    would be crashed on the road; np.inf if never within the tracks. (N,) float.

    highway-env's semantics: the first sub-step at which both are on the road and the pair
    will intersect within DT (or intersects now) decides. Intersecting now crashes both at once;
    an impact alone is applied at the next sub-step, in the same decision, except at a decision's
    last sub-step: then it is applied at the next decision's first sub-step, to each of the two
    still on the road, so it never becomes a crash when both cross at that decision's end (they
    leave the road first) and is a crash at the next decision otherwise. Whether the episode is
    still running then (all learners crossed, the step limit) is the caller's to decide."""
    hit, will, _, _ = collision_test((a.x.ravel(), a.y.ravel(), a.heading.ravel(), a.speed.ravel()),
                                     (b.x.ravel(), b.y.ravel(), b.heading.ravel(), b.speed.ravel()))
    hit, will = hit.reshape(a.x.shape), will.reshape(a.x.shape)
    touched = will.any(1)
    first = will.argmax(1)                                  # the first sub-step of contact
    decision = first // SUBSTEPS + 1
    at_once = hit[np.arange(len(first)), first] | (first % SUBSTEPS != SUBSTEPS - 1)
    both_leave = (a.arrival == decision) & (b.arrival == decision)
    crash = np.where(at_once, decision, np.where(both_leave, np.inf, decision + 1))
    return np.where(touched, crash, np.inf)


def predict_outcome(scenario, n_learners, actions):
    """An episode's outcome from its vehicles driven alone: (success, collision, steps) as
    env.IntersectionEnv would end the episode of `scenario` with k = n_learners and the learners'
    actions (MAX_STEPS, k). The first pair crash ends it as a collision if it comes no later than
    the decision at which the last learner crosses (§3.5.3 (i), (ii)) and the step limit (iii)."""
    start = initial_state(scenario, n_learners)
    plan = np.full((len(start["x"]), E.MAX_STEPS), -1)
    plan[start["learner"]] = np.asarray(actions).T
    tracks = drive_alone(start, plan)
    first, second = np.triu_indices(len(start["x"]), 1)          # Road.step's pair order
    crash = pair_crash(tracks.take(first), tracks.take(second)).min(initial=np.inf)
    crossed = tracks.arrival[start["learner"]]
    done = crossed.max() if (crossed > 0).all() else np.inf
    if crash <= min(done, E.MAX_STEPS):
        return False, True, int(crash)
    return (True, False, int(done)) if done < np.inf else (False, False, E.MAX_STEPS)


# --- against highway-env: the same episodes both ways ------------------------------------------------
def highway_state(henv):
    """An env.IntersectionEnv's vehicles in a row's layout: {field: (n_cars,) or (n_cars, 2)}."""
    bodies = [c.body for c in henv.cars]
    network = E.intersection_network()
    return {"position": np.array([b.position for b in bodies]), "heading": np.array([b.heading for b in bodies]),
            "speed": np.array([b.speed for b in bodies]), "target_speed": np.array([b.target_speed for b in bodies]),
            "crashed": np.array([b.crashed for b in bodies]), "arrived": np.array([c.arrived for c in henv.cars]),
            "impact": np.array([np.nan * np.ones(2) if b.impact is None else b.impact for b in bodies]),
            "lane": [network.get_lane(b.target_lane_index) for b in bodies]}


def vector_state(venv, b):
    """Row b of a VectorIntersectionEnv in highway_state's layout."""
    n = int(venv.present[b].sum())
    network = E.intersection_network()
    lanes = [network.get_lane(E.route_for(*ROUTES[lane // 3])[lane % 3]) for lane in venv.lane[b, :n]]
    impact = np.where(venv.impact[b, :n, None], np.stack([venv.impact_x[b, :n], venv.impact_y[b, :n]], -1), np.nan)
    return {"position": np.stack([venv.x[b, :n], venv.y[b, :n]], -1), "heading": venv.heading[b, :n], "speed": venv.speed[b, :n],
            "target_speed": venv.target_speed[b, :n], "crashed": venv.crashed[b, :n],
            "arrived": venv.arrived[b, :n], "impact": impact, "lane": lanes}


# highway-env draws from a road's generator only to pick a lane for a vehicle without a route;
# every vehicle here has one, so the views share one generator (seeded as env.py's) and never draw
ROAD_RANDOM = np.random.RandomState(0)


@dataclass
class HighwayView:
    """Row b of a VectorIntersectionEnv as the privileged policies read an env.IntersectionEnv
    (tools.rule.rule_policy, tools.planner.planner_policy): its cars (env.Car, in slot order, each with a
    highway-env body), its learners, k and its decisions so far. It reads; it is never stepped."""
    cars: list
    learners: list
    n_learners: int
    steps: int


def highway_view(venv, b):
    """Row b as a HighwayView, its bodies rebuilt from the row's arrays: the state env.IntersectionEnv
    holds at the same decision bit for bit (position, heading, speed, target speed, lane and the
    rest of the route, crash and pending impact), so a policy reading it decides as it would there
    (tests/test_vector_env.py). The bodies are built without highway-env's closest-lane search."""
    network = E.intersection_network()
    road = Road(network=network, np_random=ROAD_RANDOM)
    cars = []
    for s in range(int(venv.present[b].sum())):
        approach, turn = ROUTES[venv.lane[b, s] // 3]
        route = E.route_for(approach, turn)[venv.lane[b, s] % 3:]     # the lane it is on, then the rest
        body = E.RouteVehicle(None, [venv.x[b, s], venv.y[b, s]], venv.heading[b, s], venv.speed[b, s],
                              target_lane_index=route[0], route=route)
        body.road, body.lane_index, body.lane = road, route[0], network.get_lane(route[0])
        body.target_speed, body.crashed = venv.target_speed[b, s], bool(venv.crashed[b, s])
        body.impact = np.array([venv.impact_x[b, s], venv.impact_y[b, s]]) if venv.impact[b, s] else None
        car = E.Car(approach, turn, bool(venv.learner[b, s]), body, bool(venv.arrived[b, s]),
                    int(venv.travel_time[b, s]))
        if car.on_road:
            road.vehicles.append(body)
        cars.append(car)
    return HighwayView(cars, [c for c in cars if c.learner], venv.n_learners, int(venv.steps[b]))


def same(a, b):
    """Bit-identical: equal values (NaN equal to NaN), shapes and, for lists, elements."""
    if isinstance(a, list):
        return len(a) == len(b) and all(x is y or x == y for x, y in zip(a, b))
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))


def step_differences(henv, h_step, venv, v_step, b):
    """The names of what differs between an env.IntersectionEnv after a step and row b of a
    VectorIntersectionEnv after the same step: each step is (obs, reward, terminated, truncated,
    info), or (obs, info) after a reset."""
    (h_obs, *h_rest, h_info), (v_obs, *v_rest, v_info) = h_step, v_step
    ours = vector_state(venv, b)
    pairs = {f"state.{k}": (v, ours[k]) for k, v in highway_state(henv).items()}
    pairs.update({f"obs.{k}": (h_obs[k], v_obs[k][b]) for k in ("master", "workers")})
    pairs.update({f"info.{k}": (h_info[k], v_info[k][b]) for k in v_info})
    if h_rest:
        (h_reward, h_term, h_trunc), (v_reward, v_term, v_trunc) = h_rest, v_rest
        pairs.update({"reward.workers": (h_reward["workers"], v_reward["workers"][b]),
                      "reward.master": (h_reward["master"], v_reward["master"][b]),
                      "terminated": (h_term, v_term[b]), "truncated": (h_trunc, v_trunc[b])})
    return [name for name, (h, v) in pairs.items() if not same(h, v)]


def lockstep(scenarios, n_learners, actions, envs=None, **env_kwargs):
    """Play row b's scenario with actions[b] (MAX_STEPS, k) in env.IntersectionEnv and in one
    VectorIntersectionEnv side by side (or in the pair of subclasses `envs`), comparing every
    state, reward, flag, observation and info after the reset and after every step. Returns
    {"episodes", "steps", "steps_differing", "outcomes_differing", "outcomes": counts of success,
    collision and timeout (highway-env's), "first": the first difference, or None}."""
    henv_class, venv_class = envs or (E.IntersectionEnv, VectorIntersectionEnv)
    venv = venv_class(scenarios, n_learners, len(scenarios), autoreset_mode=AutoresetMode.DISABLED, **env_kwargs)
    henvs = [henv_class(scenarios, n_learners, **env_kwargs) for _ in scenarios]
    report = {"episodes": len(scenarios), "steps": 0, "steps_differing": 0, "outcomes_differing": 0,
              "outcomes": {"success": 0, "collision": 0, "timeout": 0}, "first": None}

    def compare(b, h_step, v_step, when):
        differing = step_differences(henvs[b], h_step, venv, v_step, b)
        if differing and report["first"] is None:
            report["first"] = f"{scenarios[b].name} (k={n_learners}) row {b} {when}: {', '.join(differing)}"
        return bool(differing)

    v_step = venv.reset(options={"scenarios": scenarios})
    for b, scenario in enumerate(scenarios):
        report["steps_differing"] += compare(b, henvs[b].reset(options={"scenario": scenario}), v_step, "at reset")
    running = np.ones(len(scenarios), bool)
    for t in range(E.MAX_STEPS):
        v_step = venv.step(actions[:, t])
        for b in np.flatnonzero(running):
            h_step = henvs[b].step(actions[b, t])
            report["steps"] += 1
            report["steps_differing"] += compare(b, h_step, v_step, f"step {t + 1}")
            if h_step[2] or h_step[3]:      # the episode ended in highway-env: outcomes compared
                running[b] = False
                info = h_step[4]
                report["outcomes"]["success" if info["success"] else "collision" if info["collision"] else "timeout"] += 1
                report["outcomes_differing"] += bool(venv.running[b]) or any(
                    v_step[4][k][b] != info[k] for k in ("success", "collision", "steps"))
        if not running.any():
            break
    return report


def check_against_highway(scenarios, n_learners=3, n_episodes=3, seed=0, envs=None, **env_kwargs):
    """The start-up check: play n_episodes of `scenarios` (spread over the list) with seeded random
    actions, half of them mostly decelerating (the sensitive, nearly stopped cars), in both sims;
    True when every step is bit-identical. Otherwise prints one line saying so and returns False:
    the machine's numeric stack (CPU, libm, NumPy build) rounds differently. The caller decides:
    training may go on (the same physics up to rounding), but a number reported as highway-env's
    must then come from env.IntersectionEnv. About half a CPU second."""
    chosen = list(scenarios)[::max(1, len(scenarios) // n_episodes)][:n_episodes]
    chosen = [s for s in chosen if len(E.select_learners(s.vehicles, n_learners)) >= n_learners] or chosen
    p_accelerate = np.where(np.arange(len(chosen)) % 2 == 0, 0.2, 0.5)[:, None, None]
    actions = (np.random.default_rng(seed).random((len(chosen), E.MAX_STEPS, n_learners)) < p_accelerate).astype(int)
    report = lockstep(chosen, n_learners, actions, envs, **env_kwargs)
    if report["first"] is not None:
        print(f"warning: the vector env is not bit-identical to highway-env on this machine ({report['first']}): "
              "another CPU or numeric build; numbers reported as highway-env's must come from highway-env")
    return report["first"] is None
