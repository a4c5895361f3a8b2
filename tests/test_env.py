"""Tests for env.py: the intersection of MAPS §3.3-3.5 worked out by hand on tiny scenarios.

Frame (env.py docstring): x east, y south, metres, origin at the intersection centre. highway-env
builds each approach lane from 111 m to 11 m out (11 m = outer_distance = right-turn radius 9 m
+ half a 4 m lane), on the right-hand side, 2 m off the axis. So a vehicle `d` metres back from
the entry of approach S sits at (2, 11 + d) and drives north at (0, -20) m/s.
Observations divide positions by 100 m and velocities by 20 m/s.
"""


import numpy as np
import pytest


import env as E
from scenarios import BASE_SCENARIOS, Scenario, V

L, B = True, False  # learner, background

# highway-env's speed controller, a = KP_A (v* - v) with KP_A = 1 / 0.6 s, integrated 15 times
# at dt = 1/15 s per decision: each sub-step keeps 1 - KP_A dt = 8/9 of the speed gap.
GAP_KEPT_PER_STEP = (8 / 9) ** 15  # ~0.171 of the gap is left after one 1 s decision


def make_env(*vehicles, n_learners=None, **kwargs):
    """An env over one hand-built scenario, reset; k defaults to the scenario's learner count."""
    k = n_learners or sum(v.learner for v in vehicles)
    env = E.IntersectionEnv([Scenario("hand", tuple(vehicles))], n_learners=k, **kwargs)
    env.reset(seed=0)
    return env


def run(env, actions, steps):
    """Step `steps` times with the same actions; the (reward, terminated, truncated, info) of each."""
    return [env.step(actions)[1:] for _ in range(steps)]


# --- Worker actions (§3.4.2) ----------------------------------------------------------------------
def test_accelerate_raises_target_speed_by_5_and_speed_follows_the_controller():
    """MAPS §3.4.2: accelerate sets v* += 5 m/s; the low-level controller then closes the gap.

    From 20 m/s: v* = 25, and after one decision v = 25 - 5 (8/9)^15 = 24.146 m/s.
    Again: v* = 30, v = 30 - (30 - 24.146) (8/9)^15 = 29.000 m/s. A third time v* stays at 30
    (clipped) and v = 30 - 1.000 (8/9)^15 = 29.829 m/s: within 0.2 m/s of a target held for one
    decision."""
    env = make_env(V("S", 75, "straight", L))
    car = env.learners[0].body
    *_, info = env.step([E.ACCELERATE])
    assert info["target_speed"][0] == 25.0
    v1 = 25 - 5 * GAP_KEPT_PER_STEP
    assert car.speed == pytest.approx(v1, abs=1e-9)
    *_, info = env.step([E.ACCELERATE])
    assert info["target_speed"][0] == 30.0
    v2 = 30 - (30 - v1) * GAP_KEPT_PER_STEP
    assert car.speed == pytest.approx(v2, abs=1e-9)
    env.step([E.ACCELERATE])
    assert car.speed == pytest.approx(30 - (30 - v2) * GAP_KEPT_PER_STEP, abs=1e-9)
    assert 30 - car.speed < 0.2


def test_target_speed_is_clipped_at_30_m_s():
    """SPEED_RANGE = (0, 30) m/s (ours; docs/deviations.md): a third accelerate keeps v* = 30."""
    env = make_env(V("S", 75, "straight", L))
    targets = [info["target_speed"][0] for *_, info in run(env, [E.ACCELERATE], 3)]
    assert targets == [25.0, 30.0, 30.0]
    assert E.SPEED_RANGE == (0.0, 30.0)


def test_decelerate_lowers_target_speed_by_5_down_to_a_standstill():
    """MAPS §3.4.2: decelerate sets v* -= 5 m/s, clipped at 0: 15, 10, 5, 0, 0. The speed follows
    without overshooting below zero and is under 0.2 m/s one decision after v* reached 0."""
    env = make_env(V("S", 75, "straight", L))
    car = env.learners[0].body
    targets, speeds = [], []
    for _ in range(5):
        *_, info = env.step([E.DECELERATE])
        targets.append(info["target_speed"][0])
        speeds.append(car.speed)
    assert targets == [15.0, 10.0, 5.0, 0.0, 0.0]
    assert speeds[0] == pytest.approx(15 + 5 * GAP_KEPT_PER_STEP, abs=1e-9)  # 15.854 m/s
    assert all(a > b >= 0 for a, b in zip(speeds, speeds[1:]))
    assert speeds[-1] < 0.2


def test_actions_of_the_wrong_shape_are_rejected():
    """Eq. 6: one action per learner, k of them."""
    env = make_env(V("S", 75, "straight", L), V("N", 75, "straight", L))
    with pytest.raises(ValueError, match="expected 2 actions"):
        env.step([E.ACCELERATE])


def test_background_vehicle_holds_20_m_s_through_a_whole_left_turn():
    """MAPS §4.2.3: background traffic keeps 20 m/s along its route and reacts to nobody.

    S-left, 0 m from the entry: a 20.4 m quarter circle of radius 13 m (ir0 -> il1), then 25 m
    down the W exit: 45.4 m at 20 m/s, so it has arrived (left the road) after 3 decisions.
    Checked every 1/15 s. The learner brakes to a stop 33 m before the N entry, out of the way."""
    env = make_env(V("S", 0, "left", B), V("N", 75, "straight", L))  # background listed first
    background = env.cars[0]
    assert not background.learner and env.learners == env.cars[1:]
    speeds, lanes, headings, original_step = [], [], [], background.body.step

    def step_and_record(dt):
        original_step(dt)
        speeds.append(background.body.speed)
        lanes.append(background.body.target_lane_index)
        headings.append(background.body.heading)

    background.body.step = step_and_record
    for _ in range(3):
        env.step([E.DECELERATE])
    # highway-env moves on to the next lane half a car (2.5 m) before a lane's end: at once at
    # the entry, and 20.4 - 2.5 = 17.9 m into the turn, 13.4 sub-steps at 20 m/s
    assert lanes[0] == ("ir0", "il1", 0)
    assert lanes.count(("ir0", "il1", 0)) >= 13
    assert lanes[-1] == ("il1", "o1", 0)                    # and left by the W exit
    assert abs(np.cos(headings[-1]) + 1) < 1e-3             # heading west (heading pi)
    assert background.arrived and background.body not in env.road.vehicles
    assert len(speeds) == 3 * E.SIMULATION_FREQUENCY
    assert np.abs(np.array(speeds) - 20.0).max() < 1e-6


# --- initial placement (§4.2.3) --------------------------------------------------------------------
# approach -> (x, y, vx, vy) of a vehicle d metres back from the entry, driving at 20 m/s
EXPECTED_START = {
    "S": lambda d: (2.0, 11.0 + d, 0.0, -20.0),     # south of the centre, driving north
    "N": lambda d: (-2.0, -11.0 - d, 0.0, 20.0),    # north, driving south
    "E": lambda d: (11.0 + d, -2.0, -20.0, 0.0),    # east, driving west
    "W": lambda d: (-11.0 - d, 2.0, 20.0, 0.0),     # west, driving east
}


@pytest.mark.parametrize("approach", E.APPROACHES)
@pytest.mark.parametrize("distance", [0.0, 37.5, 75.0])
def test_a_vehicle_d_metres_back_starts_11_plus_d_from_the_centre_at_20_m_s(approach, distance):
    """MAPS §4.2.3: start 0-75 m from the intersection entry at 20 m/s, heading into it.

    The entry is 11 m from the centre and the lane centre 2 m off the axis (module docstring)."""
    env = make_env(V(approach, distance, "straight", L))
    body = env.learners[0].body
    x, y, vx, vy = EXPECTED_START[approach](distance)
    assert body.position == pytest.approx([x, y], abs=1e-9)
    assert body.velocity == pytest.approx([vx, vy], abs=1e-9)
    assert body.speed == E.INITIAL_SPEED == 20.0
    assert np.dot(body.velocity, -body.position) > 0  # towards the centre
    workers = env._observe()["workers"]
    assert workers[0] == pytest.approx([x / 100, y / 100, vx / 20, vy / 20], abs=1e-6)


# --- observations: Eqs. 2-4 -------------------------------------------------------------------------
# A hand-built scenario whose Master slots are worked out below (scenario order: learners W10,
# N50, S30, then background N20, E40).
FIVE = (V("W", 10, "straight", L), V("N", 50, "straight", L), V("S", 30, "straight", L),
        V("N", 20, "straight", B), V("E", 40, "straight", B))


def test_master_state_orders_vehicles_n_e_s_w_then_nearest_to_the_centre():
    """Eq. 2 / eq:master_state: ordered by approach N, E, S, W, then by proximity to the centre.

    Slots: N20 (-2, -31), N50 (-2, -61), E40 (51, -2), S30 (2, 41), W10 (-21, 2), in metres,
    scaled by 1/100; velocities (0, 20), (0, 20), (-20, 0), (0, -20), (20, 0), scaled by 1/20."""
    env = make_env(*FIVE)
    master = env._observe()["master"]
    expected = [-0.02, -0.31, 0, 1,    # N, 20 m back (background)
                -0.02, -0.61, 0, 1,    # N, 50 m back (learner 1)
                0.51, -0.02, -1, 0,    # E, 40 m back (background)
                0.02, 0.41, 0, -1,     # S, 30 m back (learner 2)
                -0.21, 0.02, 1, 0]     # W, 10 m back (learner 0)
    assert master.shape == (4 * E.N_MAX,) == (20,)
    assert master == pytest.approx(expected, abs=1e-6)


def test_worker_state_is_the_learners_own_slot_of_the_master_state():
    """Eq. 4 / eq:worker_state: s^{W_i} (before z) is the same [x, y, vx, vy] as vehicle i's slot
    in s^M; learners W10, N50, S30 hold slots 4, 1, 3 (see the ordering test). Still true after
    a decision."""
    env = make_env(*FIVE)
    obs = env._observe()
    for _ in range(2):
        for learner, slot in enumerate([4, 1, 3]):
            assert np.array_equal(obs["workers"][learner], obs["master"][4 * slot:4 * slot + 4])
        obs, *_ = env.step([E.DECELERATE] * 3)


def test_master_state_is_zero_padded_after_the_vehicles_present():
    """Eq. 3: with k < N_max vehicles the last 4 (N_max - k) entries are 0: 3 vehicles -> 8 zeros."""
    env = make_env(V("S", 30, "straight", L), V("E", 40, "left", B), V("N", 50, "right", L))
    master = env._observe()["master"]
    assert np.all(master[12:] == 0)
    assert np.all(master[:12].reshape(3, 4)[:, :2] != 0)  # three real positions


def test_a_vehicle_that_crossed_leaves_the_master_state_and_its_worker_state_is_zero():
    """Eq. 3 and §3.5.3: a vehicle that arrived is off the road, so the padding grows.

    N-right learner, 0 m back: a 14.1 m quarter circle (radius 9) + 25 m of exit = 39.1 m; while
    accelerating it covers ~23 m in the first second and ~27 m in the next, arriving at step 2."""
    env = make_env(V("N", 0, "right", L), V("S", 75, "straight", L))
    obs = env._observe()
    assert np.array_equal(obs["master"][0:4], obs["workers"][0])  # N before S
    assert np.array_equal(obs["master"][4:8], obs["workers"][1])
    for step in (1, 2):
        obs, _, _, _, info = env.step([E.ACCELERATE, E.DECELERATE])
    assert info["arrived"].tolist() == [True, False]
    assert np.array_equal(obs["master"][0:4], obs["workers"][1])  # S moved up to slot 0
    assert np.all(obs["master"][4:] == 0)
    assert np.all(obs["workers"][0] == 0)


# --- rewards (Eqs. 7-8) and termination (§3.5.3) ---------------------------------------------------
def test_a_collision_costs_the_crashed_learners_300_and_terminates_the_episode():
    """Eq. 7 / eq:worker_reward: -R_collision = -300 for each learner in the collision; the
    others get -R_step = -5. §3.5.3 (ii): the episode terminates (not truncated).

    S-straight and W-straight, both 0 m from the entry: their paths cross 9 m and 13 m ahead, so
    they meet within the first second. The N learner, 75 m out, is nowhere near."""
    env = make_env(V("S", 0, "straight", L), V("W", 0, "straight", L), V("N", 75, "straight", L))
    obs, reward, terminated, truncated, info = env.step([E.ACCELERATE, E.ACCELERATE, E.DECELERATE])
    assert reward["workers"].tolist() == [-300.0, -300.0, -5.0]
    assert reward["master"] == -300.0  # Eq. 8: the worst active learner
    assert terminated and not truncated
    assert info["crashed"].tolist() == [True, True, False]
    assert info["collision"] and not info["success"]


def test_a_learner_hit_by_background_traffic_gets_minus_300():
    """Eq. 7: "involved in a collision" includes collisions with the constant-speed vehicles."""
    env = make_env(V("S", 0, "straight", L), V("W", 0, "straight", B))
    _, reward, terminated, truncated, info = env.step([E.ACCELERATE])
    assert reward["workers"].tolist() == [-300.0]
    assert terminated and not truncated and info["collision"]


def test_crossing_pays_50_once_then_the_learner_is_inactive_with_reward_0():
    """Eq. 7: +R_success = 50 on the step a learner crosses, -R_step = -5 on every step before.
    Eq. 8: afterwards it is no longer in W_active(t) (info["active"] False) and gets 0.
    Arrival at step 2 as in the zero-padding test; the S learner keeps getting -5."""
    env = make_env(V("N", 0, "right", L), V("S", 75, "straight", L))
    steps = run(env, [E.ACCELERATE, E.DECELERATE], 4)
    assert [r["workers"].tolist() for r, *_ in steps] == [[-5, -5], [50, -5], [0, -5], [0, -5]]
    assert [info["active"].tolist() for *_, info in steps] == [[True, True]] * 2 + [[False, True]] * 2
    assert [r["master"] for r, *_ in steps] == [-5, -5, -5, -5]  # min(50, -5) = -5 at step 2
    assert not any(terminated or truncated for _, terminated, truncated, _ in steps)
    # an inactive learner's actions are ignored: its target speed stays where it was (30 m/s)
    assert [info["target_speed"][0] for *_, info in steps] == [25.0, 30.0, 30.0, 30.0]
    env.step([E.DECELERATE, E.DECELERATE])
    assert env.learners[0].body.target_speed == 30.0


def test_episode_reward_sums_eq7_over_learners_and_steps():
    """§4.4 R: the cumulative Worker reward of the episode, summed over learners; the Master's
    sums Eq. 8. Crossing scenario above, 4 steps: (-5 - 5) + (50 - 5) + (0 - 5) + (0 - 5) = 25;
    the Master's: 4 x -5 = -20. episode_stats' travel time averages the learners that crossed."""
    env = make_env(V("N", 0, "right", L), V("S", 75, "straight", L))
    info = run(env, [E.ACCELERATE, E.DECELERATE], 4)[-1][-1]
    assert (info["episode_reward"], info["episode_master_reward"], info["steps"]) == (25.0, -20.0, 4)
    stats = E.episode_stats(info)
    assert stats["travel_time"] == 2.0 and stats["reward"] == 25.0 and stats["success"] == 0


def test_the_episode_terminates_when_every_learner_has_crossed():
    """§3.5.3 (i): all learners reached their destinations -> terminated, a success."""
    env = make_env(V("N", 0, "right", L))
    steps = run(env, [E.ACCELERATE], 2)
    assert [(terminated, truncated) for _, terminated, truncated, _ in steps] == [(False, False), (True, False)]
    info = steps[-1][-1]
    assert info["success"] and info["travel_time"].tolist() == [2]


def test_master_reward_is_min_over_active_workers():
    """Eq. 8 / eq:master_reward: R^M = min over W_active(t); the -300 of an inactive learner
    does not count."""
    env = make_env(V("S", 75, "straight", L))
    rewards = np.array([-5.0, 50.0, -300.0])
    assert env._master_reward(rewards, np.array([True, True, False])) == -5.0
    assert env._master_reward(rewards, np.array([True, True, True])) == -300.0


def test_master_reward_is_zero_when_no_worker_is_active():
    """Eq. 8: R^M = 0 when W_active(t) is empty."""
    env = make_env(V("S", 75, "straight", L))
    assert env._master_reward(np.array([0.0, 0.0, 0.0]), np.zeros(3, bool)) == 0.0


def test_mean_master_reward_switch_averages_active_workers():
    """MAPS §3.5.2 ablation: mean instead of min, over W_active(t): (-5 + 50) / 2 = 22.5."""
    env = make_env(V("S", 75, "straight", L), master_reward="mean")
    assert env._master_reward(np.array([-5.0, 50.0, -300.0]), np.array([True, True, False])) == 22.5
    with pytest.raises(ValueError, match="master_reward"):
        make_env(V("S", 75, "straight", L), master_reward="max")


def test_episode_is_truncated_at_50_steps_when_learners_stop_short():
    """§3.5.3 (iii), App. A: the 50-step limit truncates (terminated False, truncated True).

    Two learners 75 m out keep decelerating: they stop 33 m before the entry and never cross,
    collecting -5 on each of the 50 steps."""
    env = make_env(V("S", 75, "straight", L), V("W", 75, "straight", L))
    steps = run(env, [E.DECELERATE, E.DECELERATE], E.MAX_STEPS)
    flags = [(terminated, truncated) for _, terminated, truncated, _ in steps]
    assert flags == [(False, False)] * 49 + [(False, True)]
    assert all(r["workers"].tolist() == [-5.0, -5.0] for r, *_ in steps)
    assert env.learners[0].body.position[1] > 11.0  # still before the S entry
    assert E.MAX_STEPS == 50


# --- determinism and seeding -----------------------------------------------------------------------
def test_same_scenario_and_actions_give_bit_identical_trajectories():
    """Reproducibility (MAPS §4.2.4, fixed seed): nothing random happens inside an episode."""
    configs = list(BASE_SCENARIOS[:3])
    a, b = E.IntersectionEnv(configs), E.IntersectionEnv(configs)
    for scenario in configs:
        obs_a, _ = a.reset(options={"scenario": scenario})
        obs_b, _ = b.reset(options={"scenario": scenario})
        rng = np.random.default_rng(0)
        done = False
        while not done:
            assert obs_a["master"].tobytes() == obs_b["master"].tobytes()
            assert obs_a["workers"].tobytes() == obs_b["workers"].tobytes()
            actions = rng.integers(0, 2, 3)
            obs_a, r_a, term_a, trunc_a, _ = a.step(actions)
            obs_b, r_b, term_b, trunc_b, _ = b.step(actions)
            assert r_a["workers"].tobytes() == r_b["workers"].tobytes()
            assert (term_a, trunc_a) == (term_b, trunc_b)
            done = term_a or trunc_a


def test_reset_with_a_seed_samples_the_same_scenario():
    """Seeding: reset(seed=s) draws the scenario from the env's seeded generator,
    so equal seeds give equal scenarios, and different seeds do not all give the same one."""
    scenarios = BASE_SCENARIOS
    a, b = E.IntersectionEnv(scenarios), E.IntersectionEnv(scenarios)
    names_a = [a.reset(seed=s)[1]["scenario"] for s in range(8)]
    b.reset(seed=123)
    b.step([E.ACCELERATE] * 3)  # history must not matter
    names_b = [b.reset(seed=s)[1]["scenario"] for s in range(8)]
    assert names_a == names_b
    assert len(set(names_a)) > 1


def test_reset_restarts_the_same_scenario_from_its_initial_state():
    """§4.2.3: every episode starts from the scenario's placement, whatever came before."""
    env = E.IntersectionEnv(BASE_SCENARIOS)
    first, _ = env.reset(options={"scenario": BASE_SCENARIOS[0]})
    run(env, [E.ACCELERATE] * 3, 3)
    again, info = env.reset(options={"scenario": BASE_SCENARIOS[0]})
    assert np.array_equal(first["master"], again["master"])
    assert info["travel_time"].tolist() == [0, 0, 0] and info["target_speed"].tolist() == [20.0] * 3


# --- which vehicles learn (k = n_learners) ----------------------------------------------------------
def test_one_learner_keeps_the_first_learner_and_drops_the_other_learners():
    """§3.7.1 Phase 1 (k = 1): the first learner of s01 learns, the other two learners are not
    placed, the two background vehicles still drive: 3 vehicles on the road."""
    vehicles = BASE_SCENARIOS[0].vehicles  # S20 L, N60 L, S70 L, E5 B, W45 B
    chosen = E.select_learners(vehicles, 1)
    assert chosen == [(vehicles[0], True), (vehicles[3], False), (vehicles[4], False)]
    env = E.IntersectionEnv([BASE_SCENARIOS[0]], n_learners=1)
    obs, _ = env.reset()
    assert len(env.road.vehicles) == 3 and len(env.learners) == 1
    assert env.learners[0].approach == "S" and obs["workers"].shape == (1, 4)
    assert np.all(obs["master"][12:] == 0)  # Eq. 3: two empty slots


def test_three_learners_keep_the_scenarios_assignment():
    """§4.2.3: three learners and two constant-speed vehicles, fixed per scenario."""
    vehicles = BASE_SCENARIOS[0].vehicles
    assert [learner for _, learner in E.select_learners(vehicles, 3)] == [L, L, L, B, B]


def test_four_and_five_learners_promote_background_vehicles_in_table_order():
    """§5.3 zero-shot test (k = 5): every vehicle learns; k = 4 promotes only the first one."""
    vehicles = BASE_SCENARIOS[0].vehicles
    assert [learner for _, learner in E.select_learners(vehicles, 4)] == [L, L, L, L, B]
    assert E.select_learners(vehicles, 5) == [(v, True) for v in vehicles]
    env = E.IntersectionEnv([BASE_SCENARIOS[0]], n_learners=5)
    obs, _ = env.reset()
    assert len(env.learners) == 5 and obs["workers"].shape == (5, 4)


@pytest.mark.parametrize("k", [0, 6])
def test_a_number_of_learners_outside_1_to_5_is_rejected(k):
    """k counts vehicles of a five-vehicle scenario: 1 <= k <= 5."""
    with pytest.raises(ValueError, match="n_learners"):
        E.select_learners(BASE_SCENARIOS[0].vehicles, k)
    with pytest.raises(ValueError, match="n_learners"):
        E.IntersectionEnv([BASE_SCENARIOS[0]], n_learners=k).reset()


# --- rendering -----------------------------------------------------------------------------------------
def colours(frame):
    return {tuple(int(c) for c in px) for px in np.unique(frame.reshape(-1, 3), axis=0)}


@pytest.mark.slow
def test_render_draws_learners_green_and_background_blue():
    """env.render(): an (H, W, 3) uint8 frame of road and vehicles, not a blank screen."""
    env = E.IntersectionEnv([BASE_SCENARIOS[0]])
    env.reset()
    frame = env.render()
    assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
    seen = colours(frame)
    assert len(seen) >= 4
    assert (50, 200, 0) in seen and (100, 200, 255) in seen
    env.close()


@pytest.mark.slow
def test_render_draws_crashed_vehicles_red():
    """A collision (Eq. 7's -300 case) is visible in the frame."""
    env = make_env(V("S", 0, "straight", L), V("W", 0, "straight", B))
    env.step([E.ACCELERATE])
    assert (255, 100, 100) in colours(env.render())
    env.close()


def test_record_episode_writes_a_gif_with_five_frames_per_decision(tmp_path):
    """record_episode: one frame at reset, then one every 3 of the 15 sub-steps of a decision.
    The N-right learner crosses in 2 decisions: 1 + 2 x 5 = 11 frames."""
    from PIL import Image

    env = make_env(V("N", 0, "right", L))
    path = tmp_path / "episode.gif"
    info = E.record_episode(env, lambda obs, env: [E.ACCELERATE], path)
    assert info["success"]
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames == 11
    assert env.frames is None  # recording switched off again
    env.close()
