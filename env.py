"""The multi-agent unsignalized intersection of MAPS (§3.3-3.5, §4.1-4.2), on highway-env's 4-way road.

One episode is one scenario (scenarios.py): five vehicles, each on an approach (N, E, S, W) at
0-75 m from the intersection entry, all at 20 m/s, each with a turn and an explicit route to its
exit (§4.2.3). `n_learners` of them are driven by the learning Workers; the rest are background
traffic that holds 20 m/s along its route and reacts to nobody.

    env = IntersectionEnv(scenarios, n_learners=3)
    obs, info = env.reset(seed=0)                # obs["master"]: s^M (Eqs. 2-3); obs["workers"]: (k, 4)
    obs, reward, terminated, truncated, info = env.step(actions)   # actions: (k,) of {0, 1}
    reward["workers"]  # (k,) Eq. 7;  reward["master"]: Eq. 8

Frame and scaling (§3.3). highway-env's own frame, centred on the intersection: x points east, y
points south (screen-down), in metres. Observations divide positions by POSITION_SCALE = 100 m
and velocities by VELOCITY_SCALE = 20 m/s, the `features_range` of highway-env's intersection
Kinematics observation, but are not clipped (a 30 m/s vehicle reads 1.5): see the deviations table
(docs/deviations.md).

Learners for each k (1 <= k <= 5). A scenario lists its learners in order: k smaller than that
number keeps the first k learners and leaves the other learner slots empty (those vehicles are
not placed); k larger promotes background vehicles, in table order, to learners (k = 5 in the
zero-shot test of §5.3: every vehicle learns).

Why not `intersection-multi-agent-v0` itself: the stock env spawns an extra "challenger" and random
traffic every step, its RegulatedRoad slows non-MDP vehicles to the 10 m/s speed limit, MDPVehicle
only knows target speeds {20, 25, 30}, and its rewards are not Eq. 7. We keep highway-env's road
network, vehicle kinematics, speed and steering controllers and collision checks, and drive them
the way `AbstractEnv._simulate` does (15 Hz simulation, one decision per simulated second).
"""
import os
from dataclasses import dataclass
from functools import lru_cache

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # headless rendering; "dummy" gives blank frames

import gymnasium as gym
import numpy as np
from highway_env.envs.intersection_env import IntersectionEnv as _HighwayIntersection
from highway_env.road.road import Road
from highway_env.vehicle.controller import ControlledVehicle

# --- the paper's constants -------------------------------------------------------------------
N_MAX = 5                    # vehicles the Master can see (§3.7.1); s^M has N_KINEMATICS * N_MAX entries
APPROACHES = ("N", "E", "S", "W")    # the Master's slot order (§3.3.1)
TURNS = ("straight", "left", "right")
N_KINEMATICS = 4             # observed features per vehicle: [x, y, vx, vy] (Eqs. 2, 4)
INITIAL_SPEED = 20.0         # [m/s] every vehicle at reset, and the background's cruise speed (§4.2.3)
MAX_DISTANCE = 75.0          # [m] farthest start from the intersection entry (§4.2.3)
DECELERATE, ACCELERATE = 0, 1    # the Worker's two actions (§3.4.2)
DELTA_SPEED = 5.0            # [m/s] change of TARGET speed per action (§3.4.2)
SPEED_RANGE = (0.0, 30.0)    # [m/s] bounds on the target speed (ours: stop .. turns still in lane)
SIMULATION_FREQUENCY = 15    # [Hz] highway-env default
POLICY_FREQUENCY = 1         # [Hz] one decision per simulated second (§3.4.2)
MAX_STEPS = 50               # decisions per episode before truncation (§3.5.3, App. A)
R_SUCCESS, R_COLLISION, R_STEP = 50.0, 300.0, 5.0   # Eq. 7 / eq:worker_reward, App. A
ARRIVAL_DISTANCE = 25.0      # [m] along the exit lane: highway-env's `has_arrived` exit_distance
POSITION_SCALE, VELOCITY_SCALE = 100.0, 20.0        # [m], [m/s]: highway-env intersection ranges

# highway-env names the approaches by corner: 0 south, 1 west, 2 north, 3 east. A turn leaves by
# the corner `corner + offset` (mod 4), as its intersection road is built.
CORNER = {"S": 0, "W": 1, "N": 2, "E": 3}
EXIT_OFFSET = {"right": -1, "left": 1, "straight": 2}


@lru_cache(maxsize=1)
def intersection_network():
    """highway-env's 4-way intersection road network (built once; vehicles are ours)."""
    host = _HighwayIntersection(config={"initial_vehicle_count": 0, "spawn_probability": 0.0})
    return host.road.network


def route_for(approach, turn):
    """The three lanes from `approach` through the intersection to the exit of `turn`."""
    start = CORNER[approach]
    end = (start + EXIT_OFFSET[turn]) % 4
    return [(f"o{start}", f"ir{start}", 0), (f"ir{start}", f"il{end}", 0), (f"il{end}", f"o{end}", 0)]


class RouteVehicle(ControlledVehicle):
    """highway-env's ControlledVehicle that follows a fixed route at a commanded target speed.

    The only change: its current lane is its target lane on the route, instead of the closest of
    all 36 lanes of the network (`get_closest_lane_index`, most of the stepping cost). Steering and
    speed control read the target lane only, so trajectories are unchanged
    (benchmarks/env_speed.py checks it).
    """

    def on_state_update(self):
        self.lane_index = self.target_lane_index
        self.lane = self.road.network.get_lane(self.lane_index)


@dataclass
class Car:
    """One vehicle of an episode: its scenario entry, its simulator body and its bookkeeping."""
    approach: str
    turn: str
    learner: bool
    body: ControlledVehicle
    arrived: bool = False
    travel_time: int = 0     # decisions taken while on the road [steps]

    @property
    def on_road(self):
        return not self.arrived

    def has_arrived(self):
        """Crossed: on the exit lane and ARRIVAL_DISTANCE past the intersection (highway-env's rule)."""
        lane_index = self.body.target_lane_index
        if not (lane_index[0].startswith("il") and lane_index[1].startswith("o")):
            return False
        exit_lane = self.body.road.network.get_lane(lane_index)
        return exit_lane.local_coordinates(self.body.position)[0] >= ARRIVAL_DISTANCE


def select_learners(vehicles, n_learners):
    """Which scenario vehicles take part and which learn, for k = n_learners (module docstring).

    Returns a list of (vehicle, is_learner) in scenario order."""
    learners = [i for i, v in enumerate(vehicles) if v.learner]
    background = [i for i, v in enumerate(vehicles) if not v.learner]
    if not 1 <= n_learners <= len(vehicles):
        raise ValueError(f"n_learners must be in 1..{len(vehicles)}, got {n_learners}")
    chosen = set(learners[:n_learners]) | set(background[:max(0, n_learners - len(learners))])
    dropped = set(learners[n_learners:])
    return [(v, i in chosen) for i, v in enumerate(vehicles) if i not in dropped]


class IntersectionEnv(gym.Env):
    """k learners and the scenario's background traffic at one unsignalized intersection.

    Args:
        scenarios: list of scenarios (scenarios.py); reset() samples one uniformly with the env's
            seeded generator unless `options={"scenario": s}` names one.
        n_learners: k, how many vehicles the Workers drive (1..5).
        master_reward: "min" (Eq. 8) or "mean" (the paper's ablation of §3.5.2).
        route_lanes_only: False makes vehicles use highway-env's full closest-lane search
            (stock stepping, for the benchmark).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}
    features = N_KINEMATICS      # observed per vehicle (features_of)

    def __init__(self, scenarios, n_learners=3, master_reward="min", route_lanes_only=True,
                 render_mode="rgb_array"):
        if master_reward not in ("min", "mean"):
            raise ValueError(f"master_reward must be 'min' or 'mean', got {master_reward!r}")
        if not scenarios:
            raise ValueError("no scenarios given")
        if not 1 <= n_learners <= N_MAX:
            raise ValueError(f"n_learners must be in 1..{N_MAX}, got {n_learners}")
        self.scenarios = list(scenarios)
        self.n_learners = n_learners
        self.master_reward = master_reward
        self.n_max = self.master_slots(self.scenarios)
        features = self.features
        self.vehicle_class = RouteVehicle if route_lanes_only else ControlledVehicle
        self.render_mode = render_mode
        self.network = intersection_network()
        self.viewer = None
        self.frames = None   # a list while an episode is being recorded (record_episode)
        self.action_space = gym.spaces.MultiDiscrete([2] * n_learners)
        self.observation_space = gym.spaces.Dict({
            "master": gym.spaces.Box(-np.inf, np.inf, (features * self.n_max,), np.float32),
            "workers": gym.spaces.Box(-np.inf, np.inf, (n_learners, features), np.float32),
        })

    def master_slots(self, scenarios):
        """How many vehicles s^M holds: N_MAX, the paper's cap (Eq. 3). A scenario of more vehicles
        is driven whole; s^M holds the first N_MAX in Eq. 2's order."""
        return N_MAX

    # --- reset: place the scenario's vehicles (§4.2.3) ------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        if "scenario" in options:
            self.scenario = options["scenario"]
        else:
            self.scenario = self.scenarios[int(self.np_random.integers(len(self.scenarios)))]
        self.road = Road(network=self.network, np_random=np.random.RandomState(0))
        self.cars = [self._place(v, learner)
                     for v, learner in select_learners(self.scenario.vehicles, self.n_learners)]
        self.learners = [c for c in self.cars if c.learner]
        self.steps = 0
        self.episode_reward = self.episode_master_reward = 0.0
        return self._observe(), self._info(np.zeros(self.n_learners, bool))

    def _place(self, vehicle, learner):
        route = route_for(vehicle.approach, vehicle.turn)
        lane = self.network.get_lane(route[0])
        s = lane.length - vehicle.distance            # distance is measured back from the entry
        body = self.vehicle_class(self.road, lane.position(s, 0), lane.heading_at(s),
                                  INITIAL_SPEED, target_lane_index=route[0],
                                  target_speed=INITIAL_SPEED, route=list(route))
        # highway-env picked the closest lane, which at distance 0 may be a turn lane (a tie at
        # the entry): the vehicle is on its route's first lane.
        body.lane_index, body.lane = route[0], lane
        self.road.vehicles.append(body)
        return Car(vehicle.approach, vehicle.turn, learner, body)

    # --- step: Eq. 6 actions at 1 Hz, 15 Hz simulation -----------------------------------------
    def step(self, actions):
        actions = np.asarray(actions).reshape(-1)
        if actions.shape != (self.n_learners,):
            raise ValueError(f"expected {self.n_learners} actions, got shape {actions.shape}")
        active = np.array([c.on_road for c in self.learners])   # W_active(t) of Eq. 8
        for car, action in zip(self.learners, actions):
            if car.on_road:
                delta = DELTA_SPEED if action == ACCELERATE else -DELTA_SPEED
                car.body.target_speed = float(np.clip(car.body.target_speed + delta, *SPEED_RANGE))
        self._simulate()
        self.steps += 1

        crashed_any = False
        for car in self.cars:
            if car.on_road:
                car.travel_time += 1
                crashed_any |= car.body.crashed
        for car in self.cars:                      # vehicles that crossed leave the road, or
            if car.on_road and not car.body.crashed and car.has_arrived():   # they would U-turn
                car.arrived = True
                self.road.vehicles.remove(car.body)
        worker_rewards = np.zeros(self.n_learners)
        for i, car in enumerate(self.learners):
            if active[i]:
                worker_rewards[i] = self._worker_reward(car)

        terminated = crashed_any or not any(c.on_road for c in self.learners)   # §3.5.3 (i), (ii)
        truncated = not terminated and self.steps >= MAX_STEPS                 # §3.5.3 (iii)
        reward = {"workers": worker_rewards, "master": self._master_reward(worker_rewards, active)}
        self.episode_reward += worker_rewards.sum()
        self.episode_master_reward += reward["master"]
        return self._observe(), reward, terminated, truncated, self._info(active)

    def _simulate(self):
        """One decision period: as AbstractEnv._simulate, act then integrate at 15 Hz."""
        dt = 1.0 / SIMULATION_FREQUENCY
        for frame in range(SIMULATION_FREQUENCY // POLICY_FREQUENCY):
            self.road.act()
            self.road.step(dt)
            if self.frames is not None and frame % 3 == 0:
                self.frames.append(self.render())

    # --- rewards: Eqs. 7 and 8 ------------------------------------------------------------------
    def _worker_reward(self, car):
        """r^{W_i} (Eq. 7 / eq:worker_reward) of a learner active this step: -300 in a collision,
        +50 on crossing (it arrived during this step), else -5."""
        if car.body.crashed:
            return -R_COLLISION
        if car.arrived:
            return R_SUCCESS
        return -R_STEP

    def _master_reward(self, worker_rewards, active):
        """R^M (Eq. 8 / eq:master_reward): min over W_active(t), 0 when it is empty; or the mean."""
        if not active.any():
            return 0.0
        rewards = worker_rewards[active]
        return float(rewards.min() if self.master_reward == "min" else rewards.mean())

    # --- observations: Eqs. 2-4 -----------------------------------------------------------------
    @staticmethod
    def kinematics(body):
        """[x, y, vx, vy], scaled (module docstring)."""
        x, y = body.position
        vx, vy = body.velocity
        return [x / POSITION_SCALE, y / POSITION_SCALE, vx / VELOCITY_SCALE, vy / VELOCITY_SCALE]

    def features_of(self, car):
        """One vehicle's observed features (Eqs. 2, 4): its kinematics."""
        return self.kinematics(car.body)

    def _observe(self):
        """s^M (Eqs. 2-3): vehicles on the road by approach N, E, S, W, then nearest to the
        centre first, the first n_max of them, zero-padded to features * n_max; s^{W_i} without z
        (Eq. 4): each learner's own features (zeros once it has left the road)."""
        f = self.features
        on_road = [c for c in self.cars if c.on_road]
        on_road.sort(key=lambda c: (APPROACHES.index(c.approach), np.linalg.norm(c.body.position)))
        master = np.zeros(f * self.n_max, np.float32)
        for slot, car in enumerate(on_road[:self.n_max]):
            master[f * slot:f * slot + f] = self.features_of(car)
        workers = np.zeros((self.n_learners, f), np.float32)
        for i, car in enumerate(self.learners):
            if car.on_road:
                workers[i] = self.features_of(car)
        return {"master": master, "workers": workers}

    def _info(self, active):
        crashed = np.array([c.body.crashed for c in self.learners])
        arrived = np.array([c.arrived for c in self.learners])
        return {
            "scenario": self.scenario.name,
            "active": active,                        # learners whose step this was
            "arrived": arrived,
            "crashed": crashed,
            "collision": any(c.body.crashed for c in self.cars),
            "success": bool(arrived.all()) and not any(c.body.crashed for c in self.cars),
            "travel_time": np.array([c.travel_time for c in self.learners]),
            "target_speed": np.array([c.body.target_speed for c in self.learners]),
            "steps": self.steps,
            "episode_reward": float(self.episode_reward),          # R of §4.4: sum over learners of Eq. 7
            "episode_master_reward": float(self.episode_master_reward),
        }

    def min_distance(self):
        """The smallest centre-to-centre distance [m] between two vehicles on the road (inf with
        fewer than two): the danger label of §5.2.2 is min_distance() < 5 m."""
        positions = np.array([c.body.position for c in self.cars if c.on_road]).reshape(-1, 2)
        gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)[np.triu_indices(len(positions), 1)]
        return float(gaps.min()) if len(gaps) else float("inf")

    # --- rendering --------------------------------------------------------------------------------
    def render(self):
        """An RGB frame (H, W, 3) of the whole intersection: learners green, background blue,
        crashed vehicles red. Headless (SDL_VIDEODRIVER=offscreen)."""
        from highway_env.envs.common.graphics import EnvViewer   # imports pygame: only if used
        if self.viewer is None:
            self.viewer = EnvViewer(self, config=RENDER_CONFIG)
        for car in self.cars:
            car.body.color = (255, 100, 100) if car.body.crashed else (
                (50, 200, 0) if car.learner else (100, 200, 255))
        self.viewer.display()
        return self.viewer.get_image()

    # the attributes EnvViewer reads from the env it draws
    vehicle = None
    observation_type = None
    action_type = None
    config = {"simulation_frequency": SIMULATION_FREQUENCY}

    def close(self):
        if self.viewer is not None:
            self.viewer.close()
            self.viewer = None



class Lockstep:
    """`num_envs` IntersectionEnvs stepped together behind the vector env's interface
    (vector_env.VectorIntersectionEnv without autoreset): reset(options={"scenarios": one per row}),
    step((B, k) actions) for the rows still `running`, every result stacked row by row, and a
    finished row's last observation and info kept. train.py plays on it when vector_env.py is not
    there: the same episodes, one highway-env simulation per row."""

    def __init__(self, scenarios, n_learners, num_envs, master_reward="min"):
        self.scenarios, self.n_learners, self.num_envs = list(scenarios), n_learners, num_envs
        self.envs = [IntersectionEnv(scenarios, n_learners, master_reward) for _ in range(num_envs)]
        self.running = np.zeros(num_envs, bool)

    def reset(self, *, options):
        self.last = [env.reset(options={"scenario": s}) for env, s in zip(self.envs, options["scenarios"])]
        self.running[:] = True
        return self._stacked()

    def step(self, actions):
        rewards = {"workers": np.zeros((self.num_envs, self.n_learners)), "master": np.zeros(self.num_envs)}
        terminated, truncated = np.zeros(self.num_envs, bool), np.zeros(self.num_envs, bool)
        for b in np.flatnonzero(self.running):
            obs, reward, terminated[b], truncated[b], info = self.envs[b].step(actions[b])
            self.last[b] = obs, info
            rewards["workers"][b], rewards["master"][b] = reward["workers"], reward["master"]
        self.running &= ~(terminated | truncated)
        obs, info = self._stacked()
        return obs, rewards, terminated, truncated, info

    def _stacked(self):
        """(obs, info) of every row, each entry stacked: (B, ...)."""
        return tuple({key: np.array([part[n][key] for part in self.last]) for key in self.last[0][n]} for n in (0, 1))


def episode_stats(info):
    """The §4.4 metrics of one finished episode, from its last info: success, collision, the
    cumulative reward R, the Master's, and the mean travel time of the learners that crossed."""
    crossed = info["travel_time"][info["arrived"]]
    return {"scenario": info["scenario"], "success": int(info["success"]), "collision": int(info["collision"]),
            "reward": info["episode_reward"], "master_reward": info["episode_master_reward"],
            "travel_time": float(crossed.mean()) if len(crossed) else float("nan"), "steps": info["steps"]}


RENDER_CONFIG = {
    "screen_width": 600, "screen_height": 600,
    "scaling": 3.2,                      # [px/m]: 600 px show +-94 m, every start (<= 86 m)
    "centering_position": [0.5, 0.5],
    "offscreen_rendering": True, "render_agent": False,
}


def record_episode(env, policy, path, scenario=None, seed=None, fps=5):
    """Run one episode with `policy(obs, env) -> actions` and write it to a GIF at `path`.

    Returns the final info dict. Frames are taken every 3 simulation steps (5 per decision)."""
    from PIL import Image
    obs, info = env.reset(seed=seed, options={"scenario": scenario} if scenario else None)
    env.frames = [env.render()]
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs, env))
        done = terminated or truncated
    frames, env.frames = env.frames, None
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return info
