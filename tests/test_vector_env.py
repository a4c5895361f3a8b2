"""Tests for vector_env.py: the intersection as arrays equals env.IntersectionEnv (highway-env) bit
for bit, step by step, and behaves as a gymnasium vector env (autoreset, reset_mask, errors).

The frame and units are env.py's (tests/test_env.py works them out by hand): x east, y south, m.
"""
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import env as E
import vector_env as V
from scenarios import Scenario, V as Veh, configurations
from tools import planner
from tools.rule import rule_policy

L, B = True, False   # learner, background
MIXES = {"uniform": 0.5, "mostly-decelerate": 0.2, "mostly-accelerate": 0.8}   # P(accelerate)


def random_actions(n, k, p_accelerate, seed):
    return (np.random.default_rng(seed).random((n, E.MAX_STEPS, k)) < p_accelerate).astype(int)


def hand(*vehicles, name="hand"):
    return Scenario(name, tuple(vehicles))


# --- bit-identical to highway-env -------------------------------------------------------------------
@pytest.mark.slow
def test_every_state_reward_and_observation_equals_highway_env_step_by_step():
    """Six of the 72 for each k = 1, 3, 5, four of them mostly decelerating, on both sims at once
    (vector_env.lockstep): positions, headings, speeds, target speeds, lanes, crashed flags,
    pending impacts, rewards, terminated/truncated, both observations and the info, bit for bit,
    after every step; k = 5 with the mean Master reward (Eq. 8's ablation).
    Mostly-decelerate episodes are the sensitive ones: nearly stopped cars saturate the steering.
    The sample crashes, times out and succeeds, so the equality covers every way an episode ends."""
    outcomes = {"success": 0, "collision": 0, "timeout": 0}
    mixes = [MIXES["mostly-decelerate"]] * 4 + [MIXES["uniform"], MIXES["mostly-accelerate"]]
    for k, variant in ((1, {}), (3, {}), (5, {"master_reward": "mean"})):
        scenarios = configurations()[k::12][:6]       # a spread over the bases and rotations
        actions = np.concatenate([random_actions(1, k, p, seed=k + n) for n, p in enumerate(mixes)])
        report = V.lockstep(scenarios, k, actions, **variant)
        assert report["first"] is None, report["first"]
        assert report["steps_differing"] == report["outcomes_differing"] == 0
        outcomes = {o: n + report["outcomes"][o] for o, n in outcomes.items()}
    assert all(n > 0 for n in outcomes.values()), outcomes


@pytest.mark.slow
def test_play_actions_gives_highway_envs_final_outcomes():
    """play_actions: B episodes once with fixed per-row actions; its final info per row is the one
    env.IntersectionEnv ends the same episode with."""
    scenarios = configurations()[:6]
    actions = random_actions(6, 3, 0.5, seed=3)
    info = V.play_actions(scenarios, 3, actions)
    env = E.IntersectionEnv(scenarios, 3)
    for b, scenario in enumerate(scenarios):
        env.reset(options={"scenario": scenario})
        done, t = False, 0
        while not done:
            *_, terminated, truncated, h_info = env.step(actions[b, t])
            done, t = terminated or truncated, t + 1
        for key in ("success", "collision", "steps", "episode_reward", "arrived", "crashed", "travel_time"):
            assert V.same(h_info[key], info[key][b]), (scenario.name, key)


# --- rewards and termination (Eq. 7, §3.5.3) --------------------------------------------------------
def test_a_scripted_crash_gives_minus_300_and_ends_only_its_own_row():
    """S-straight and E-straight learners 20 m from their entries, both accelerating, meet in the
    middle: both crash, each gets -R_collision = -300 (Eq. 7), the Master min(-300, -300) (Eq. 8),
    and the episode terminates as a collision. A lone car in the row beside it keeps driving."""
    crash = hand(Veh("S", 20, "straight", L), Veh("E", 20, "straight", L), name="crash")
    alone = hand(Veh("N", 75, "straight", L), Veh("W", 75, "right", L), name="alone")
    venv = V.VectorIntersectionEnv([crash, alone], 2, num_envs=2, autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(options={"scenarios": [crash, alone]})
    for _ in range(E.MAX_STEPS):
        _, reward, terminated, truncated, info = venv.step(np.ones((2, 2), int))
        if terminated[0]:
            break
    assert list(reward["workers"][0]) == [-E.R_COLLISION, -E.R_COLLISION] and reward["master"][0] == -300
    assert info["collision"][0] and not info["success"][0] and not truncated[0]
    assert info["crashed"][0].all() and not venv.running[0]
    assert venv.running[1] and not info["collision"][1] and (reward["workers"][1] == -E.R_STEP).all()


# --- gymnasium vector conventions -------------------------------------------------------------------
def test_next_step_autoreset_restarts_a_finished_row_at_the_following_step():
    """NEXT_STEP (gymnasium's default): the step after a row ends returns that row's first
    observation of a new episode, zero reward, neither flag; the other row steps on."""
    quick = hand(Veh("S", 0, "right", L), name="quick")        # crosses in a few steps
    slow = hand(Veh("N", 75, "straight", L), name="slow")
    venv = V.VectorIntersectionEnv([quick], 1, num_envs=2)
    first_obs, _ = venv.reset(options={"scenarios": [quick, slow]})
    done_at = None
    for t in range(10):
        obs, reward, terminated, truncated, info = venv.step(np.ones((2, 1), int))
        if done_at is not None:
            break
        if terminated[0]:
            done_at = t
    assert done_at is not None and not terminated[1]
    assert np.array_equal(obs["master"][0], first_obs["master"][0]) and info["steps"][0] == 0
    assert reward["workers"][0, 0] == 0 and not terminated[0] and not truncated[0]
    assert info["steps"][1] == done_at + 2 and info["scenario"][0] == "quick"


def test_disabled_autoreset_keeps_a_finished_row_until_reset_mask_restarts_it():
    quick = hand(Veh("S", 0, "right", L), name="quick")
    slow = hand(Veh("N", 75, "straight", L), name="slow")
    venv = V.VectorIntersectionEnv([quick, slow], 1, num_envs=2, autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(options={"scenarios": [quick, slow]})
    while venv.running[0]:
        obs, *_, info = venv.step(np.ones((2, 1), int))
    frozen = (obs["master"][0].copy(), info["steps"][0], info["success"][0])
    obs, reward, terminated, truncated, info = venv.step(np.ones((2, 1), int))
    assert np.array_equal(obs["master"][0], frozen[0]) and (info["steps"][0], info["success"][0]) == frozen[1:]
    assert reward["workers"][0, 0] == 0 and not terminated[0] and not truncated[0]
    obs, info = venv.reset(options={"reset_mask": np.array([True, False]), "scenarios": [slow]})
    assert info["scenario"][0] == "slow" and info["steps"][0] == 0 and venv.running[0]
    assert info["steps"][1] == frozen[1] + 1          # row 1 was not reset


def test_seeded_draws_follow_env_intersection_envs_stream():
    """reset(seed) draws each reset row's scenario as env.IntersectionEnv.reset does (one seeded
    generator, row order, then autoresets): with one row, the same scenarios in the same order."""
    scenarios = configurations()
    env = E.IntersectionEnv(scenarios, 3)
    expected = [env.reset(seed=7 if n == 0 else None)[1]["scenario"] for n in range(4)]
    venv = V.VectorIntersectionEnv(scenarios, 3, num_envs=1)
    drawn = [venv.reset(seed=7)[1]["scenario"][0]]
    while len(drawn) < 4:
        *_, terminated, truncated, info = venv.step(np.ones((1, 3), int))
        if terminated[0] or truncated[0]:
            drawn.append(venv.step(np.ones((1, 3), int))[4]["scenario"][0])
    assert drawn == expected


# --- bad arguments ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, message", [
    ({"n_learners": 0}, "n_learners must be in 1..5"),
    ({"n_learners": 6}, "n_learners must be in 1..5"),
    ({"num_envs": 0}, "num_envs must be a positive int"),
    ({"master_reward": "max"}, "master_reward must be 'min' or 'mean'"),
    ({"autoreset_mode": AutoresetMode.SAME_STEP}, "autoreset_mode must be"),
    ({"scenarios": []}, "no scenarios given"),
    ({"scenarios": [hand(Veh("S", 0, "right", L))], "n_learners": 2}, "n_learners must be in 1..1"),
])
def test_bad_arguments_raise_a_clear_error(kwargs, message):
    args = {"scenarios": configurations()[:2], "n_learners": 3, **kwargs}
    with pytest.raises(ValueError, match=message):
        V.VectorIntersectionEnv(**args)


def test_bad_actions_and_reset_options_raise_a_clear_error():
    venv = V.VectorIntersectionEnv(configurations()[:2], 3, num_envs=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected actions of shape \(2, 3\)"):
        venv.step(np.ones((2, 2), int))
    with pytest.raises(ValueError, match="actions must be 0"):
        venv.step(np.full((2, 3), 2))
    with pytest.raises(ValueError, match="expected 2 scenarios"):
        venv.reset(options={"scenarios": configurations()[:1]})
    with pytest.raises(ValueError, match="reset_mask must be a bool array of shape"):
        venv.reset(options={"reset_mask": np.ones(3, bool)})
    with pytest.raises(ValueError, match=r"expected actions of shape \(2, 50, 3\)"):
        V.play_actions(configurations()[:2], 3, np.ones((2, 10, 3), int))


# --- vehicles alone: tracks and the pair test ----------------------------------------------------------
def test_a_lone_vehicles_track_is_highway_envs_trajectory():
    """drive_alone records every sub-step; at each decision's end it is where env.IntersectionEnv
    puts the same vehicle alone on the road, bit for bit, and it leaves the road at the same step."""
    scenario = hand(Veh("W", 30, "left", L))
    actions = np.array([[0, 0, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]])
    tracks = V.drive_alone(V.initial_state(scenario, 1), actions)
    env = E.IntersectionEnv([scenario], 1)
    env.reset(seed=0)
    body, t = env.learners[0].body, 0
    while env.learners[0].on_road:
        env.step(actions[:, t])
        end = (t + 1) * V.SUBSTEPS - 1
        assert (tracks.x[0, end], tracks.y[0, end], tracks.heading[0, end], tracks.speed[0, end]) == \
               (body.position[0], body.position[1], body.heading, body.speed)
        t += 1
    assert tracks.arrival[0] == t and np.isnan(tracks.x[0, t * V.SUBSTEPS:]).all()


def test_a_pending_impact_is_applied_at_the_first_sub_step_as_highway_env_applies_it():
    """drive_alone from a state with a pending impact (a vehicle caught mid-episode): the impact
    is added at the first sub-step and the vehicle is crashed from then on, braking with straight
    wheels; after one decision it is where env.IntersectionEnv puts it, bit for bit."""
    scenario = hand(Veh("W", 30, "left", L))
    env = E.IntersectionEnv([scenario], 1)
    env.reset(seed=0)
    body = env.learners[0].body
    start = dict(V.initial_state(scenario, 1), impact=np.array([True]), impact_x=np.array([0.3]),
                 impact_y=np.array([-0.2]))
    body.impact = np.array([0.3, -0.2])
    tracks = V.drive_alone(start, np.array([[E.ACCELERATE]]))
    env.step([E.ACCELERATE])
    end = V.SUBSTEPS - 1
    assert body.crashed and (tracks.x[0, end], tracks.y[0, end], tracks.heading[0, end], tracks.speed[0, end]) == \
           (body.position[0], body.position[1], body.heading, body.speed)
    assert (np.diff(tracks.speed[0, :V.SUBSTEPS]) < 0).all()


# A configuration whose first learner, always accelerating alone (k = 1), first touches a background
# car by an impact flagged at a decision's last sub-step (a base scenario of an earlier table, turned
# by 180 degrees).
LAST_SUB_STEP = Scenario("last-sub-step", (Veh("N", 20, "straight", True), Veh("S", 60, "straight", True),
                                           Veh("N", 70, "right", True), Veh("W", 5, "left", False),
                                           Veh("E", 45, "straight", False)))


@pytest.mark.slow
def test_outcomes_predicted_from_vehicles_alone_are_the_episodes_outcomes():
    """predict_outcome (drive_alone + pair_crash over every pair) gives each episode's success,
    collision and step count as the joint simulation does, over a spread of the 72 and two
    action mixes for k = 3; and on LAST_SUB_STEP, k = 1, always accelerating, where the first
    contact is an impact flagged at a decision's last sub-step, so the crash is the next decision's."""
    scenarios = configurations()[::8]
    for p in (MIXES["uniform"], MIXES["mostly-decelerate"]):
        actions = random_actions(len(scenarios), 3, p, seed=4)
        info = V.play_actions(scenarios, 3, actions)
        for b, scenario in enumerate(scenarios):
            assert V.predict_outcome(scenario, 3, actions[b]) == \
                   (info["success"][b], info["collision"][b], info["steps"][b]), scenario.name
    s01 = LAST_SUB_STEP
    env = E.IntersectionEnv([s01], 1)
    env.reset(seed=0)
    steps = [env.step([E.ACCELERATE]) for _ in range(2)]
    assert not steps[0][2] and steps[1][2] and steps[1][4]["collision"]     # crashed at decision 2
    assert V.predict_outcome(s01, 1, np.ones((E.MAX_STEPS, 1), int)) == (False, True, 2)


def test_an_impact_flagged_as_both_cars_cross_never_becomes_a_crash():
    """A learner closing on the car ahead on its approach (both turning right) touches it at the
    last sub-step of decision 3, at whose end both have crossed: they leave the road before the
    impact is applied, so highway-env ends the episode a success, and so does predict_outcome."""
    scenario = hand(Veh("E", 34.7, "right", L), Veh("E", 10.5, "right", B), Veh("N", 51.9, "right", B))
    actions = np.ones((E.MAX_STEPS, 1), int)
    env = E.IntersectionEnv([scenario], 1)
    env.reset(seed=0)
    steps = [env.step(actions[t]) for t in range(3)]
    assert steps[2][4]["success"] and all(c.body.impact is not None for c in env.cars[:2])   # flagged, not applied
    assert V.predict_outcome(scenario, 1, actions) == (True, False, 3)


# --- the privileged policies read a row as highway-env's vehicles -----------------------------------
def assert_views_match(scenarios, k, actions, planner_decisions=0):
    """Play row b's scenario with actions[b] on the vector env and on env.IntersectionEnv side by
    side; before every decision, highway_view(venv, b) holds highway-env's state (every body's
    position, heading, speed, target speed, crash, pending impact, lane, target lane and the rest
    of its route, each car's bookkeeping, the step count) and the rule policy decides the same on
    both; so does the planner on the first `planner_decisions` decisions of row 0."""
    venv = V.VectorIntersectionEnv(scenarios, k, len(scenarios), autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(options={"scenarios": scenarios})
    henvs = [E.IntersectionEnv(scenarios, k) for _ in scenarios]
    for henv, scenario in zip(henvs, scenarios):
        henv.reset(options={"scenario": scenario})
    for t in range(E.MAX_STEPS):
        for b in np.flatnonzero(venv.running):
            view, henv = V.highway_view(venv, b), henvs[b]
            ours, theirs = V.highway_state(view), V.highway_state(henv)
            assert all(V.same(theirs[key], ours[key]) for key in theirs), (scenarios[b].name, t)
            bookkeeping = lambda env: ([(c.approach, c.turn, c.learner, c.arrived, c.travel_time, c.body.lane_index,
                                         c.body.target_lane_index, c.body.route) for c in env.cars],
                                       [id(c) for c in env.learners] == [id(c) for c in env.cars if c.learner],
                                       env.n_learners, env.steps)
            assert bookkeeping(view) == bookkeeping(henv), (scenarios[b].name, t)
            assert np.array_equal(rule_policy(None, view), rule_policy(None, henv))
            if b == 0 and t < planner_decisions:
                assert np.array_equal(planner.planner_policy(None, view), planner.planner_policy(None, henv))
            henv.step(actions[b, t])
        venv.step(actions[:, t])
        if not venv.running.any():
            break


def test_a_highway_view_of_a_row_is_highway_envs_state_and_the_teachers_decide_alike():
    """highway_view, what the imitation's teachers and QMIXwD's expert read: on a spread of the 72
    mostly decelerating (nearly stopped cars, the sensitive case), and on LAST_SUB_STEP with k = 1
    always accelerating, whose second decision starts with an impact pending (flagged at the
    first decision's last sub-step), where the planner too must see it to decide alike."""
    scenarios = configurations()[::18]
    assert_views_match(scenarios, 3, random_actions(len(scenarios), 3, MIXES["mostly-decelerate"], seed=5))
    assert_views_match([LAST_SUB_STEP], 1, np.ones((1, E.MAX_STEPS, 1), int), planner_decisions=2)
    venv = V.VectorIntersectionEnv([LAST_SUB_STEP], 1, 1)
    venv.reset(options={"scenarios": [LAST_SUB_STEP]})
    venv.step([[E.ACCELERATE]])
    assert [c.body.impact is not None for c in V.highway_view(venv, 0).cars] == [True, True, False]
