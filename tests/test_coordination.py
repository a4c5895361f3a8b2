"""Tests for tools/coordination.py: the simple behaviours, vehicles driven alone under every plan, the
pairwise compatibility of plans and the joint search that decide whether a configuration needs
coordination (MAPS §4.2.2)."""
import copy
import itertools

import numpy as np
import pytest

import env as E
import scenarios as S
from tools import coordination as C
from tools import generator as G
from tools import planner as P

# Learners 0 and 1 touch at the last sub-step of the decision in which both cross (an impact, not
# yet a crash): highway-env removes them before the impact is applied, so the joint plan succeeds.
LAST_SUBSTEP = G.draw(2000, 15, 3)
LAST_SUBSTEP_PLANS = (55, 198, 0)
# Learner 0 under plan 544 touches a background vehicle at the last sub-step of the decision in
# which it crosses (the 5th) and the background vehicle does not: no crash if the episode ends
# then (the others accelerate throughout and have crossed), a crash otherwise.
DEADLINE = G.draw(2000, 46, 3)
DEADLINE_PLANS = ((544, 1023, 1023), (544, 0b0000111111, 0b0000111111))


def test_a_plan_is_ten_actions_then_accelerate_and_there_are_1024():
    """Module docstring (plans): row q is q in binary, D = 0, A = 1; 2^10 plans per learner."""
    plans = C.sequences()
    assert plans.shape == (1024, 10) and len({tuple(p) for p in plans}) == 1024
    assert C.plan_name(plans[0]) == "D" * 10 and C.plan_name(plans[-1]) == "A" * 10
    assert C.plan_name(plans[0b0011111111]) == "DDAAAAAAAA"
    assert C.plan_actions("DDA") == [E.DECELERATE, E.DECELERATE, E.ACCELERATE]


def test_the_simple_behaviours_are_named_and_cover_every_radius():
    """Module docstring: keep-speed both ways, fixed yielding and priority to the right at 5..50 m
    in 5 m steps, and the 1,024 common plans; each name gives a policy."""
    names = [name for name, _, _ in C.simple_behaviours()]
    assert len(names) == len(set(names)) == 2 + 10 + 10 + 1024
    assert C.RADII == (5, 10, 15, 20, 25, 30, 35, 40, 45, 50)
    assert {"keep-speed-A", "keep-speed-D", "fixed-yield-5m", "fixed-yield-50m", "yield-right-35m",
            "common-AAAAAAAAAA", "common-DDDAAAAAAA"} <= set(names)
    assert all(callable(C.behaviour_policy(name)) for name in names[:22] + names[-2:])


def test_keep_speed_alternates_accelerate_and_decelerate_for_the_whole_episode():
    """§3.4.2: there is no "maintain speed" action, so keeping speed means alternating, in both phases."""
    env = E.IntersectionEnv([S.BASE_SCENARIOS[0]])
    for name, first in (("keep-speed-A", E.ACCELERATE), ("keep-speed-D", E.DECELERATE)):
        env.reset()
        seen = []
        for _ in range(4):
            seen.append(C.behaviour_policy(name)(None, env).tolist())
            env.step(seen[-1])
        assert seen == [[first] * 3, [1 - first] * 3] * 2


def test_priority_to_the_right_yields_to_the_right_only():
    """A learner from S with one vehicle nearer the centre 10 m away: fixed yielding yields to it
    from either side, priority to the right only when it comes from E (the driver's right)."""
    x, y = np.array([[0.0, 8.0]]), np.array([[30.0, 24.0]])     # learner at (0, 30), the other 10 m away
    on_road, slots = np.ones((1, 2), bool), np.array([[0]])
    for other, right in (("E", True), ("W", False)):
        approach = np.array([[E.APPROACHES.index("S"), E.APPROACHES.index(other)]])
        act = lambda kind, r: C.reactive_actions(np.array([kind]), np.array([r]), np.array([0]), x, y,
                                                 on_road, approach, slots)[0, 0]
        assert act(C.YIELD, 15.0) == E.DECELERATE and act(C.YIELD, 5.0) == E.ACCELERATE
        assert act(C.YIELD_RIGHT, 15.0) == (E.DECELERATE if right else E.ACCELERATE)


@pytest.mark.slow
def test_the_reactive_behaviours_give_the_same_outcomes_in_a_batch_and_in_the_env():
    """play (vector_env, all 22 in one batch) and env.IntersectionEnv episodes agree (k = 3)."""
    scenario = G.draw(3000, 4, 3)
    names = [name for name, _, _ in C.reactive_behaviours()]
    for k in (3,):
        env = E.IntersectionEnv([scenario], k)
        played = [C.run_episode(env, C.behaviour_policy(name), scenario)["success"] for name in names]
        assert C.play([scenario] * len(names), k, names).tolist() == played


def highway_track(car, actions):
    """(S, 4) states [x, y, heading, speed] of a copy of a highway-env body stepped alone as
    IntersectionEnv._simulate steps it, taking actions (None: keep the target speed) until it has
    crossed; and the decision at whose end it crossed (inf: never)."""
    body = copy.copy(car.body)
    body.position, body.action, body.route = car.body.position.copy(), dict(car.body.action), list(car.body.route)
    states = []
    for t, action in enumerate(actions):
        if action is not None:
            delta = E.DELTA_SPEED if action == E.ACCELERATE else -E.DELTA_SPEED
            body.target_speed = float(np.clip(body.target_speed + delta, *E.SPEED_RANGE))
        for _ in range(P.SUBSTEPS):
            body.act()
            body.step(P.DT)
            states.append([*body.position, body.heading, body.speed])
        if E.Car(car.approach, car.turn, car.learner, body).has_arrived():
            return np.array(states), t + 1
    return np.array(states), np.inf


def test_solo_tracks_are_highway_envs_tracks_bit_for_bit():
    """Each learner under plan q alone: the same states as a copy of its highway-env body stepped
    through the same actions; background vehicles keep their speed."""
    scenario = S.BASE_SCENARIOS[1]
    solos = C.solo_tracks(scenario, 3)
    env = E.IntersectionEnv([scenario], 3)
    env.reset(options={"scenario": scenario})
    for car, solo in zip(env.cars, solos):
        for q in ([5, 700, 1023] if car.learner else [0]):
            states, arrival = highway_track(car, C.sequences()[q].tolist() + [E.ACCELERATE] * 40 if car.learner
                                            else [None] * 50)
            assert np.array_equal(solo.state[q, :len(states)], states)
            assert np.isnan(solo.state[q, len(states):]).all() and solo.arrival[q] == arrival


def joint_success(per, pairs, plan):
    """A joint plan's success from the search's inputs (module docstring: every pair)."""
    return (all(per[i][0][q] for i, q in enumerate(plan)) and all(pairs[a, b][plan[a], plan[b]] for a, b in pairs)
            and max(per[i][2][q] for i, q in enumerate(plan)) <= min(per[i][1][q] for i, q in enumerate(plan)))


@pytest.mark.slow
def test_predicted_joint_plans_succeed_exactly_when_they_do_in_the_env():
    """Module docstring (solvable): from solo tracks and pair tables, 24 random joint plans (and those
    with a last-sub-step impact) are predicted to succeed exactly when env.IntersectionEnv says so
    (the pair tables only for the plans tried)."""
    rng = np.random.default_rng(0)
    for scenario, plans in ((G.draw(1000, 36, 3), [tuple(rng.integers(0, 1024, 3)) for _ in range(24)]),
                            (LAST_SUBSTEP, [LAST_SUBSTEP_PLANS]), (DEADLINE, DEADLINE_PLANS)):
        solos = C.solo_tracks(scenario, 3)
        per = C.with_background(solos)
        tried = [np.isin(np.arange(1024), [p[i] for p in plans]) for i in range(3)]
        pairs = C.learner_pairs(solos, [(t, d, a) for t, (_, d, a) in zip(tried, per)])
        env = E.IntersectionEnv([scenario], 3)
        seen = set()
        for plan in plans:
            info = C.run_episode(env, C.open_loop([C.plan_name(C.sequences()[q]) for q in plan]), scenario)
            assert joint_success(per, pairs, plan) == info["success"], (scenario.name, plan)
            seen.add(info["success"])
        assert seen == ({True, False} if len(plans) > 1 else {True})
        if scenario is DEADLINE:
            latest = [max(per[i][2][q] for i, q in enumerate(plan)) for plan in DEADLINE_PLANS]
            assert latest[0] <= per[0][1][544] == 5 < latest[1]     # every learner across by then, or not


def test_an_impact_at_the_last_sub_step_of_a_crossing_is_no_crash():
    """Module docstring: learners 0 and 1 of LAST_SUBSTEP touch at the last sub-step of the
    decision in which both cross. planner.contacts reports an impact there; pair_status lets the
    pair pass, and the env agrees (the previous test replays it)."""
    solos = C.solo_tracks(LAST_SUBSTEP, 3)
    a, b = (C.take(solos[i], [LAST_SUBSTEP_PLANS[i]]) for i in (0, 1))
    first, crash = P.contacts(a.state, b.state)
    assert np.isfinite(first[0, 0]) and not crash[0, 0] and first[0, 0] % P.SUBSTEPS == P.SUBSTEPS - 1
    assert a.arrival[0] == b.arrival[0] == first[0, 0] // P.SUBSTEPS + 1
    assert C.pair_status(a, b)[0][0, 0]


def test_the_joint_search_counts_what_enumeration_counts():
    """joint_search's matrix products with deadlines against enumerating all 8^3 joint plans of
    random tables (valid plans, arrivals, deadlines, pairwise ok)."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        per = [(rng.random(8) < 0.8, np.where(rng.random(8) < 0.3, rng.integers(3, 7, 8), np.inf),
                rng.integers(2, 7, 8).astype(float)) for _ in range(3)]
        pairs = {key: rng.random((8, 8)) < 0.6 for key in ((0, 1), (0, 2), (1, 2))}
        good = [p for p in itertools.product(range(8), repeat=3) if joint_success(per, pairs, p)]
        count, found = C.joint_search(per, pairs)
        assert count == len(good)
        assert (found is None) == (not good) and (found is None or found in good)


@pytest.mark.slow
def test_a_configuration_that_needs_coordination_is_examined_as_such():
    """examine: no simple behaviour, a plan that replays, the chance floor from the count."""
    found = C.examine(G.draw(1000, 36, 3))
    assert found.simple is None and found.replayed and len(found.plan) == 3
    assert 0 < found.successes < 2 ** 30 and found.chance() == found.successes / 2 ** 30
    assert C.examine(S.BASE_SCENARIOS[0], 3, reactive="keep-speed-A").simple == "keep-speed-A"
