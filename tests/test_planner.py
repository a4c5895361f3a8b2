"""Tests for planner.py: the privileged receding-horizon planner (not the paper's method).

Its predictions are checked against env.step, and it is shown solving a conflict that the rule
policy of scenarios.py (MAPS §4.2.2's "rule-based policies") fails."""
import numpy as np

import coordination as C
import env as E
import planner as P
import scenarios as S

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


def play(env, scenario, decelerations):
    """The open-loop joint plan "learner i decelerates decelerations[i] times, then accelerates"
    played in the env; returns the last info."""
    return S.run_episode(env, C.open_loop(["D" * n for n in decelerations]), scenario)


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
    assert S.outcome(S.run_episode(env, S.rule_policy, MERGE)) == "collision"
    for name in ("common-AAAAAAAAAA", "keep-speed-A", "fixed-yield-20m"):
        assert S.outcome(S.run_episode(env, C.behaviour_policy(name), MERGE)) == "collision", name
    info = S.run_episode(env, P.planner_policy, MERGE)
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
    """Same signature as scenarios.rule_policy: (obs, env) -> (k,) actions in {0, 1}."""
    scenario = S.BASE_SCENARIOS[0]
    env = E.IntersectionEnv([scenario], 3)
    obs, _ = env.reset(options={"scenario": scenario})
    actions = P.planner_policy(obs, env)
    assert actions.shape == (3,) and set(actions.tolist()) <= {E.DECELERATE, E.ACCELERATE}
    assert env.action_space.contains(actions)
