"""Tests for research/routes.py: every vehicle's route observed (--route-obs, diagnostic g), in
highway-env and in the vector env alike."""
import numpy as np

import env as E
import vector_env as V
from research import routes as R
from scenarios import Scenario, V as Vehicle, configurations
from test_env import B, L, make_env
from test_vector_env import MIXES, random_actions


def route_env(*vehicles):
    """A RouteEnv over one hand-built scenario, reset (test_env.make_env's, observing routes)."""
    env = R.RouteEnv([Scenario("hand", tuple(vehicles))], n_learners=sum(v.learner for v in vehicles))
    env.reset(seed=0)
    return env


# tests/test_env.py's scenario FIVE with mixed turns (a turn
# does not move a vehicle's start, so the slots are FIVE's: N20, N50, E40, S30, W10)
ROUTES = (Vehicle("W", 10, "left", L), Vehicle("N", 50, "straight", L), Vehicle("S", 30, "right", L),
          Vehicle("N", 20, "left", B), Vehicle("E", 40, "straight", B))


def test_routes_append_each_vehicles_turn_as_a_one_hot_in_its_master_slot_and_worker_state():
    """RouteEnv: every vehicle reads [x, y, vx, vy, straight, left, right]: s^M is N_MAX slots
    of 7 in Eq. 2's order, a Worker's own state is (k, 7), its slot of s^M, and the observation
    space says so. The left-turner W10 reads [0, 1, 0], the straight N50 [1, 0, 0], the
    right-turner S30 [0, 0, 1]; the kinematics are the paper env's. Still true after a
    decision."""
    env, plain = route_env(*ROUTES), make_env(*ROUTES)
    assert R.N_ROUTE_FEATURES == 7 and env.features == 7 and plain.features == 4
    assert env.observation_space["master"].shape == (7 * E.N_MAX,) == (35,)
    assert env.observation_space["workers"].shape == (3, 7)
    obs, plain_obs = env._observe(), plain._observe()
    for _ in range(2):
        assert obs["master"].shape == (35,) and obs["workers"].shape == (3, 7)
        slots = obs["master"].reshape(E.N_MAX, 7)
        assert np.array_equal(slots[:, :4], plain_obs["master"].reshape(E.N_MAX, 4))
        assert slots[:, 4:].tolist() == [[0, 1, 0], [1, 0, 0], [1, 0, 0], [0, 0, 1], [0, 1, 0]]  # N20 .. W10
        for learner, slot in enumerate([4, 1, 3]):            # W10 (left), N50 (straight), S30 (right)
            assert np.array_equal(obs["workers"][learner], slots[slot])
        assert obs["workers"][:, 4:].tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 1]]
        obs, *_ = env.step([E.DECELERATE] * 3)
        plain_obs, *_ = plain.step([E.DECELERATE] * 3)


def test_routes_zero_pad_the_slots_after_the_vehicles_present_and_the_paper_env_has_none():
    """Eq. 3 with 7 features: 3 vehicles fill 21 entries and 14 zeros follow. The paper's env
    observes 4 per vehicle (tests/test_env.py)."""
    vehicles = (Vehicle("S", 30, "straight", L), Vehicle("E", 40, "left", B), Vehicle("N", 50, "right", L))
    master = route_env(*vehicles)._observe()["master"]
    assert np.all(master[21:] == 0) and master[:21].reshape(3, 7)[:, 4:].sum(1).tolist() == [1, 1, 1]
    default = make_env(*vehicles)
    assert default.features == 4 and default._observe()["master"].shape == (4 * E.N_MAX,)
    assert default._observe()["workers"].shape == (2, 4)



def test_the_route_envs_step_alike_and_play_on_the_vector_env():
    """RouteEnv and RouteVectorEnv side by side (vector_env.lockstep with the pair): every state,
    observation (7 features a vehicle) and reward bit for bit, k = 5 and the mean Master reward."""
    scenarios = configurations()[5::12][:6]
    actions = np.concatenate([random_actions(1, 5, MIXES["mostly-decelerate"], seed=n) for n in range(6)])
    report = V.lockstep(scenarios, 5, actions, envs=R.ENVS, master_reward="mean")
    assert report["first"] is None and report["steps_differing"] == 0
    assert R.observing(True) == R.ENVS and R.observing(False) == (E.IntersectionEnv, V.VectorIntersectionEnv)
