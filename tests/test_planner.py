"""Tests for tools/planner.py: the privileged receding-horizon planner (not the paper's method).

Its predictions are checked against env.step, and it is shown solving a conflict that the rule
policy of tools/rule.py (MAPS §4.2.2's "rule-based policies") fails."""
import numpy as np
import pytest

import env as E
import scenarios as S
import vector_env as VE
from tools import coordination as C
from tools import planner as P
from tools import rule as R

# One learner coming from the east straight through, one background car from the north turning
# right: both leave by the west exit at the same moment. The rule policy yields once, then speeds
# up into the background car's tail on the exit lane; decelerating twice lets it cross behind.
MERGE = S.Scenario("merge", (S.V("E", 30, "straight", True), S.V("N", 30, "right", False)))
# Two configurations of 3 learners and 2 background vehicles that plans "decelerate n, then
# accelerate" solve (the planner's family); simple behaviours solve them too.
CROSSING = S.Scenario("crossing", (S.V("S", 25, "straight", True), S.V("E", 65, "right", True),
                                   S.V("N", 40, "right", True), S.V("E", 20, "straight", False),
                                   S.V("N", 70, "straight", False)))
LEFT_TURNS = S.Scenario("left-turns", (S.V("W", 25, "left", True), S.V("S", 65, "left", True),
                                       S.V("N", 40, "left", True), S.V("E", 60, "right", False),
                                       S.V("E", 20, "right", False)))
# A base scenario of the 72 turned by 90 degrees, where the planner's plan passes 0.4 m from
# another vehicle and a plan of its family keeps 1.5 m throughout.
GRAZE = S.rotate(S.BASE_SCENARIOS[11], 1)


def play(env, scenario, decelerations):
    """The open-loop joint plan "learner i decelerates decelerations[i] times, then accelerates"
    played in the env; returns the last info."""
    return C.run_episode(env, C.open_loop(["D" * n for n in decelerations]), scenario)


def test_a_plan_decelerates_n_times_then_accelerates():
    """Module docstring: plan n is n decelerations, then accelerations until the learner crossed."""
    assert [P.plan_action(3, t) for t in range(5)] == [E.DECELERATE] * 3 + [E.ACCELERATE] * 2
    assert [P.plan_action(0, t) for t in range(2)] == [E.ACCELERATE] * 2


def test_predictions_match_the_env_for_joint_plans():
    """Module docstring (exact prediction): for every joint plan tried on CROSSING (3 learners, 2
    background cars), the predicted success equals the env's, a predicted collision is one the env
    has within the same or next decision (a pair about to touch is a collision a sub-step later),
    and predicted travel times are the env's."""
    scenario = CROSSING
    env = E.IntersectionEnv([scenario], 3)
    env.reset(options={"scenario": scenario})
    first, travel, learners = P.predict(env)
    assert first.shape == travel.shape == (P.PLANS,) * 3 and learners == [0, 1, 2]
    success = np.isinf(first) & np.isfinite(travel)
    plans = [tuple(np.argwhere(success)[0]), tuple(np.argwhere(~success)[0]), (0, 0, 0), (8, 8, 8), (2, 5, 1)]
    for plan in plans:
        info = play(env, scenario, plan)
        assert info["success"] == success[plan], plan
        if np.isfinite(first[plan]):
            assert info["collision"] and info["steps"] - first[plan] // P.SUBSTEPS in (1, 2), plan
        if info["success"]:
            assert info["travel_time"].sum() == travel[plan], plan


def test_the_planner_solves_a_merge_that_the_rule_policy_fails():
    """The receding-horizon planner gets the learner across MERGE; the rule policy, always
    accelerating, keep-speed and fixed yielding at 20 m collide."""
    env = E.IntersectionEnv([MERGE], 1)
    assert R.outcome(C.run_episode(env, R.rule_policy, MERGE)) == "collision"
    for name in ("common-AAAAAAAAAA", "keep-speed-A", "fixed-yield-20m"):
        assert R.outcome(C.run_episode(env, C.behaviour_policy(name), MERGE)) == "collision", name
    info = C.run_episode(env, P.planner_policy, MERGE)
    assert info["success"] and info["travel_time"].tolist() == [5]


def test_a_found_plan_stays_a_success_and_re_planning_only_shortens_it():
    """Module docstring: plan n > 0 is plan n - 1 a decision later, so once the planner predicts a
    success it does at every later decision, and the predicted sum of remaining travel times falls
    by at least one per learner still on the road (LEFT_TURNS, 3 learners)."""
    scenario = LEFT_TURNS
    env = E.IntersectionEnv([scenario], 3)
    obs, info = env.reset(options={"scenario": scenario})
    plan, done = P.search(env), False
    assert plan.success
    while not done:
        on_road = sum(c.on_road for c in env.learners)
        obs, _, terminated, truncated, info = env.step(P.planner_policy(obs, env))
        done = terminated or truncated
        if not done:
            later = P.search(env)
            assert later.success and later.travel_time <= plan.travel_time - on_road
            plan = later
    assert info["success"]


def test_planner_policy_returns_one_action_per_learner_like_the_rule_policy():
    """Same signature as tools.rule.rule_policy: (obs, env) -> (k,) actions in {0, 1}."""
    scenario = S.BASE_SCENARIOS[0]
    env = E.IntersectionEnv([scenario], 3)
    obs, _ = env.reset(options={"scenario": scenario})
    actions = P.planner_policy(obs, env)
    assert actions.shape == (3,) and set(actions.tolist()) <= {E.DECELERATE, E.ACCELERATE}
    assert env.action_space.contains(actions)


@pytest.mark.slow
def test_the_vector_policy_plays_the_planners_episodes():
    """Module docstring: vector_policy, every row searched in one batch, chooses what planner_policy
    chooses: the same outcomes, steps and travel times as env.IntersectionEnv episodes, and
    situations() reads a vector row's state as situation() reads the highway-env bodies."""
    scenarios = [CROSSING, LEFT_TURNS]
    info = VE.play(scenarios, 3, P.vector_policy())
    for b, scenario in enumerate(scenarios):
        played = C.run_episode(E.IntersectionEnv([scenario], 3), P.planner_policy, scenario)
        assert (info["success"][b], info["steps"][b]) == (played["success"], played["steps"])
        assert info["travel_time"][b].tolist() == played["travel_time"].tolist()
    env, venv = E.IntersectionEnv([CROSSING], 3), VE.VectorIntersectionEnv([CROSSING], 3)
    obs, _ = env.reset(options={"scenario": CROSSING})
    venv.reset(options={"scenarios": [CROSSING]})
    for _ in range(2):                   # into the intersection: some vehicles on their turn lanes
        actions = P.planner_policy(obs, env)
        obs, *_ = env.step(actions)
        venv.step(actions[None])
    ours, theirs = P.situation(env), P.situations(venv, [0])[0]
    assert all(np.array_equal(ours.start[k], theirs.start[k]) for k in P.STATE_KEYS)
    assert (ours.learners, ours.decisions) == (theirs.learners, theirs.decisions)
    assert (ours.start["lane"] % 3 > 0).any()


def rectangle_gap(a, b):
    """Distance [m] between two disjoint rectangles (4, 2): the least corner-to-edge distance."""
    def to_edge(p, q, r):
        t = np.clip(np.dot(p - q, r - q) / np.dot(r - q, r - q), 0, 1)
        return np.linalg.norm(p - (q + t * (r - q)))
    return min(to_edge(p, poly[i], poly[(i + 1) % 4]) for corners, poly in ((a, b), (b, a)) for p in corners
               for i in range(4))


def closest_approach(scenario, policy):
    """An episode of `policy` on `scenario` (3 learners), and the least distance [m] between a
    learner's body and another vehicle's over its sub-steps (the actions replayed with the
    vehicles driven alone, bit for bit the episode until a collision)."""
    env = E.IntersectionEnv([scenario], 3)
    obs, info = env.reset(options={"scenario": scenario})
    actions, done = [], False
    while not done:
        actions.append(policy(obs, env))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        done = terminated or truncated
    start = VE.initial_state(scenario, 3)
    plan = np.full((len(start["x"]), E.MAX_STEPS), E.ACCELERATE)
    plan[start["learner"], :len(actions)] = np.array(actions).T
    plan[~start["learner"]] = -1
    tracks = VE.drive_alone(start, plan)
    gap = np.inf
    for s in range(tracks.x.shape[1]):
        on = np.flatnonzero(~np.isnan(tracks.x[:, s]))
        cx, cy = VE.corners(tracks.x[on, s], tracks.y[on, s], tracks.heading[on, s])
        for i in range(len(on)):
            for j in range(i + 1, len(on)):
                if start["learner"][on[i]] or start["learner"][on[j]]:
                    gap = min(gap, rectangle_gap(np.stack([cx[i], cy[i]], 1), np.stack([cx[j], cy[j]], 1)))
    return info, gap


@pytest.mark.slow
def test_the_margin_planner_keeps_its_gap_where_the_planner_grazes():
    """Module docstring (margin): on GRAZE both succeed; the planner's learners pass within
    MARGIN of another vehicle, the margin planner's bodies stay at least MARGIN apart throughout."""
    plain, plain_gap = closest_approach(GRAZE, P.planner_policy)
    margin, margin_gap = closest_approach(GRAZE, P.margin_planner_policy)
    assert plain["success"] and margin["success"]
    assert plain_gap < P.MARGIN <= margin_gap
