"""Tests for scenarios.py: the 72 configurations of MAPS §4.2 (18 bases x 4 rotations), their
geometry in the env, scenario files, the solvable / non-trivial checks of §4.2.2, and the
generated configurations and test split of issue 10."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest


import env as E
import scenarios as S


def rotation_matrix(k):
    """R(90 deg * k). In the env frame (x east, y south) it turns the map clockwise: N -> E."""
    c, s = np.cos(np.pi / 2 * k), np.sin(np.pi / 2 * k)
    return np.array([[c, -s], [s, c]])


def positions(env):
    return np.array([car.body.position for car in env.cars])   # (n_vehicles, 2) [m]


def velocities(env):
    return np.array([car.body.velocity for car in env.cars])   # (n_vehicles, 2) [m/s]


# --- the table (§4.2.1, §4.2.3) ----------------------------------------------------------------------
def test_there_are_18_base_scenarios_of_3_learners_and_2_background_vehicles():
    """§4.2.1: 18 base scenarios. §4.2.3: five vehicles 0-75 m from the entry, three learners and
    two constant-speed vehicles; the learners come first (k = 1 trains the first)."""
    assert len(S.BASE_SCENARIOS) == 18
    assert len({b.name for b in S.BASE_SCENARIOS}) == 18
    for base in S.BASE_SCENARIOS:
        assert S.validate(base) is base
        assert [v.learner for v in base.vehicles] == [True, True, True, False, False]
        assert all(0 <= v.distance <= E.MAX_DISTANCE == 75 for v in base.vehicles)


def test_72_configurations_are_distinct_and_each_base_appears_at_4_rotations():
    """§4.2.1: every base at 0, 90, 180 and 270 degrees gives 72 unique configurations."""
    configs = S.configurations()
    assert len(configs) == 72
    assert len({c.name for c in configs}) == 72
    assert len({c.vehicles for c in configs}) == 72  # no scenario is its own rotation
    by_base = {}
    for c in configs:
        by_base.setdefault(c.base, []).append(c.rotation)
    assert len(by_base) == 18 and all(sorted(r) == [0, 1, 2, 3] for r in by_base.values())


def test_rotating_a_quarter_turn_moves_each_approach_one_place_clockwise():
    """§4.2.1 rotation: N -> E -> S -> W -> N; distances, turns and roles are kept."""
    base = S.Scenario("four", (S.V("N", 10, "left", True), S.V("E", 20, "right", True),
                               S.V("S", 30, "straight", False), S.V("W", 40, "left", False)))
    turned = S.rotate(base, 1)
    assert [v.approach for v in turned.vehicles] == ["E", "S", "W", "N"]
    assert [(v.distance, v.turn, v.learner) for v in turned.vehicles] == \
        [(v.distance, v.turn, v.learner) for v in base.vehicles]
    assert (turned.name, turned.base, turned.rotation) == ("four-r90", "four", 1)


@pytest.mark.parametrize("base", S.BASE_SCENARIOS, ids=lambda b: b.name)
def test_four_quarter_turns_give_back_the_original_vehicles(base):
    """STYLE §6 paper fact: four rotations give back the original geometry."""
    assert S.rotate(base, 4).vehicles == base.vehicles
    assert S.rotate(S.rotate(S.rotate(S.rotate(base, 1), 1), 1), 1).vehicles == base.vehicles
    assert S.rotate(S.rotate(base, 1), 3).rotation == 0


@pytest.mark.parametrize("k", [1, 2, 3])
def test_a_rotated_configuration_starts_at_the_rotated_positions(k):
    """§4.2.1 in the env frame: rotating a scenario by k quarter turns places every vehicle at
    R(90 deg k) p and drives it at R(90 deg k) v, where p, v are the unrotated start."""
    base = S.BASE_SCENARIOS[0]
    env = E.IntersectionEnv([base])
    env.reset(options={"scenario": base})
    p, v = positions(env), velocities(env)
    env.reset(options={"scenario": S.rotate(base, k)})
    R = rotation_matrix(k)
    assert np.allclose(positions(env), p @ R.T, atol=1e-9)
    assert np.allclose(velocities(env), v @ R.T, atol=1e-9)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_a_rotated_configuration_drives_the_rotated_trajectory(k):
    """§4.2.1: the road is symmetric, so the same actions give the rotated trajectory, the same
    rewards and the same outcome (s02: one seeded random action sequence, to the end)."""
    base = S.BASE_SCENARIOS[1]
    plain, turned = E.IntersectionEnv([base]), E.IntersectionEnv([base])
    plain.reset(options={"scenario": base})
    turned.reset(options={"scenario": S.rotate(base, k)})
    R, rng, done = rotation_matrix(k), np.random.default_rng(0), False
    while not done:
        actions = rng.integers(0, 2, 3)
        _, r_plain, term, trunc, info_plain = plain.step(actions)
        _, r_turned, *flags, info_turned = turned.step(actions)
        assert np.allclose(positions(turned), positions(plain) @ R.T, atol=1e-6)
        assert np.array_equal(r_turned["workers"], r_plain["workers"])
        assert flags == [term, trunc]
        done = term or trunc
    assert S.outcome(info_turned) == S.outcome(info_plain)


# --- scenario files --------------------------------------------------------------------------------
GOOD = {"name": "mine", "vehicles": [
    {"approach": "S", "distance": 20, "turn": "straight", "learner": True},
    {"approach": "E", "distance": 5.5, "turn": "left", "learner": False}]}


def write(tmp_path, data):
    path = tmp_path / "scenarios.json"
    path.write_text(json.dumps(data))
    return path


def with_vehicle(**change):
    """GOOD with its first vehicle changed (a value of None deletes the field)."""
    vehicle = {k: v for k, v in {**GOOD["vehicles"][0], **change}.items() if v is not None}
    return [{"name": "mine", "vehicles": [vehicle] + GOOD["vehicles"][1:]}]


@pytest.mark.parametrize("data, field", [
    (with_vehicle(approach="X"), "approach"),            # not N, E, S or W
    (with_vehicle(distance=None), "distance"),           # missing
    (with_vehicle(distance=90), "distance"),             # beyond 75 m (§4.2.3)
    (with_vehicle(distance="20"), "distance"),           # a string, not a number
    (with_vehicle(distance=True), "distance"),           # JSON true is no distance
    (with_vehicle(turn="u-turn"), "turn"),
    (with_vehicle(learner="yes"), "learner"),
    ([{"name": "mine", "vehicles": {"approach": "S"}}], "vehicles"),   # not a list
], ids=["unknown-approach", "missing-distance", "distance-90", "distance-string", "distance-bool",
        "unknown-turn", "learner-not-bool", "vehicles-not-a-list"])
def test_a_bad_scenario_file_names_the_scenario_and_the_field(tmp_path, data, field):
    """load_scenarios: a one-line ScenarioError saying which scenario and which field."""
    with pytest.raises(S.ScenarioError) as error:
        S.load_scenarios(write(tmp_path, data))
    assert "'mine'" in str(error.value) and field in str(error.value)


@pytest.mark.parametrize("data", [GOOD, [], "s01"], ids=["object", "empty", "string"])
def test_a_scenario_file_must_hold_a_non_empty_list(tmp_path, data):
    """JSON shape (scenarios.py docstring): a list of scenarios."""
    with pytest.raises(S.ScenarioError, match="non-empty JSON list"):
        S.load_scenarios(write(tmp_path, data))


def test_two_vehicles_closer_than_10_m_on_one_approach_are_rejected():
    """validate(): vehicles 5 m apart on approach S would start overlapping (5 m long cars)."""
    bad = S.Scenario("tight", (S.V("S", 20, "straight", True), S.V("S", 25, "left", False)))
    with pytest.raises(S.ScenarioError, match="'tight'.*approach S"):
        S.validate(bad)


def test_the_72_configurations_round_trip_through_a_json_file(tmp_path):
    """to_json -> file -> load_scenarios gives back every name and vehicle (ints become floats)."""
    configs = S.configurations()
    loaded = S.load_scenarios(write(tmp_path, [S.to_json(c, rotation=c.rotation) for c in configs]))
    assert [(s.name, s.vehicles) for s in loaded] == [(c.name, c.vehicles) for c in configs]
    assert S.load_scenarios(write(tmp_path, [GOOD]))[0].vehicles == (
        S.V("S", 20.0, "straight", True), S.V("E", 5.5, "left", False))


# --- solvable and non-trivial (§4.2.2) --------------------------------------------------------------
FAST_SUBSET = ["s01-r0", "s04-r90", "s07-r180", "s10-r270", "s13-r0", "s16-r90"]


def test_rule_policy_solves_configurations_on_which_naive_policies_crash():
    """§4.2.2: solvable (a rule-based policy gets all 3 learners across, no collision) and
    non-trivial (always accelerating, or keeping speed, collides), on 6 of the 72; `python
    scenarios.py` runs the full check."""
    configs = {c.name: c for c in S.configurations()}
    env = E.IntersectionEnv(list(configs.values()), n_learners=3)
    for name in FAST_SUBSET:
        assert S.outcome(S.run_episode(env, S.rule_policy, configs[name])) == "success", name
        assert S.outcome(S.run_episode(env, S.always_accelerate, configs[name])) == "collision", name
        assert S.outcome(S.run_episode(env, S.keep_speed, configs[name])) == "collision", name


def test_keep_speed_alternates_accelerate_and_decelerate():
    """§3.4.2: there is no "maintain speed" action, so keeping speed means alternating."""
    env = E.IntersectionEnv([S.BASE_SCENARIOS[0]])
    env.reset()
    seen = []
    for _ in range(4):
        seen.append(S.keep_speed(None, env).tolist())
        env.step(seen[-1])
    assert seen == [[1, 1, 1], [0, 0, 0], [1, 1, 1], [0, 0, 0]]


def test_every_configuration_is_solvable_for_1_3_and_5_learners_and_non_trivial_for_1_and_3(capsys):
    """§4.2.2 on all 72 configurations, k = 3, 1 and 5 (`python scenarios.py`): solvable for every
    k, by the rule policy and by the search; non-trivial (the rule the 72 were frozen under) for
    k = 1 and 3, not for 5 (every vehicle learns: keep-speed or always-accelerate often succeeds).
    The generator's stricter rule (fixed-yield must fail too) is reported: fixed-yield solves 12."""
    assert S.main([]) == 0
    out = capsys.readouterr().out
    assert "k=3: solvable 72/72, non-trivial 72/72" in out
    assert "k=1: solvable 72/72, non-trivial 72/72" in out
    assert "k=5: solvable 72/72, non-trivial 32/72" in out
    assert out.count("search solves 72/72") == 3
    assert out.count("non-trivial by the generator's rule (keep-speed, always-accelerate and "
                     "fixed-yield all fail) 60/72") == 2


def test_rule_policy_drives_every_rotation_of_a_base_scenario_the_same_way():
    """§4.2.1: a rotation changes only the approach directions, so the rule policy must give the
    same outcome and the same per-learner travel times at 0, 90, 180 and 270 degrees. (A vehicle
    placed exactly at the entry once started on a turn lane on one approach only.)"""
    env = E.IntersectionEnv(S.configurations(), 3)
    for base in S.BASE_SCENARIOS:
        runs = [S.run_episode(env, S.rule_policy, S.rotate(base, k)) for k in range(4)]
        for info in runs[1:]:
            assert info["success"] == runs[0]["success"], base.name
            assert info["travel_time"].tolist() == runs[0]["travel_time"].tolist(), base.name


# --- generated configurations and the test split (issue 10) ----------------------------------------
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the committed splits and their commands: python scenarios.py --generate N --seed S --out FILE
SPLITS = {"test": ("splits/test.json", 200, 1000), "train": ("splits/train.json", 1000, 0)}
TEST_SEED = SPLITS["test"][2]


def scenarios_cli(*args):
    return subprocess.run([sys.executable, os.path.join(ROOT, "scenarios.py"), *args],
                          capture_output=True, text=True, cwd=ROOT)


def split_lines(split="test"):
    with open(os.path.join(ROOT, SPLITS[split][0])) as f:
        return f.read().splitlines()


def test_a_draw_is_five_vehicles_in_the_paper_ranges_with_the_first_k_learning():
    """Module docstring (§4.2.3 ranges): approach N/E/S/W, a turn, 0-75 m on a 0.1 m grid; draws
    of one seed differ, and each draw is the same every time."""
    draws = [S.draw(7, d, 2) for d in range(50)]
    assert S.draw(7, 3, 2) == draws[3] and len({d.vehicles for d in draws}) == 50
    for d in draws:
        assert [v.learner for v in d.vehicles] == [True, True, False, False, False]
        for v in d.vehicles:
            assert v.approach in E.APPROACHES and v.turn in E.TURNS
            assert 0 <= v.distance <= 75 and round(v.distance * 10) == v.distance * 10


def test_the_same_seed_generates_the_same_configurations():
    """Module docstring: same seed, same configurations (two runs in one process); another seed
    gives others. Every kept draw passed every filter, so it comes after the rejected ones."""
    kept, rejected, draws = S.generate(2, 5)
    again, rejected_again, _ = S.generate(2, 5)
    assert kept == again and rejected == rejected_again
    assert draws == kept[-1]["draw"] + 1 == sum(rejected.values()) + 2
    assert {e["name"] for e in S.generate(2, 6)[0]}.isdisjoint(e["name"] for e in kept)


@pytest.mark.parametrize("entry", [0, 1, 99, 199])
def test_a_configuration_of_the_test_split_passes_every_filter_when_re_checked_from_its_json(tmp_path, entry):
    """Every accepted configuration, read back through load_scenarios: it is the draw it names,
    no vehicles closer than 10 m on one approach, background alone safe, keep-speed,
    always-accelerate and fixed-yield fail, and the search solves it as the file says."""
    record = json.loads(split_lines()[1 + entry].rstrip(","))
    scenario = S.load_scenarios(write(tmp_path, [record]))[0]
    assert scenario.vehicles == S.draw(TEST_SEED, record["draw"], 3).vehicles
    env = E.IntersectionEnv([scenario], 3)
    assert not S.background_collides(env, scenario)
    for _, policy in S.NAIVE:
        assert not S.run_episode(env, policy, scenario)["success"]
    assert S.solve(env, scenario) == record["solved_by"]
    assert S.rejection(env, scenario) == (None, record["solved_by"])


@pytest.mark.parametrize("split", SPLITS)
def test_a_split_file_is_the_output_of_its_command_on_a_prefix(split):
    """splits/test.json holds 200 configurations with 3 learners (seed 1000), splits/train.json 1000
    (seed 0); `--generate 2 --seed S` prints the file's first 2 lines byte for byte (the generator
    keeps draws in order, so a prefix is cheap to redo)."""
    path, size, seed = SPLITS[split]
    lines = split_lines(split)
    assert lines[0] == "[" and lines[-1] == "]" and len(lines) == size + 2
    records = [json.loads(line.rstrip(",")) for line in lines[1:-1]]
    assert len({r["name"] for r in records}) == size and all(r["name"].startswith(f"g{seed}-") for r in records)
    assert all(sum(v["learner"] for v in r["vehicles"]) == 3 for r in records)
    run = scenarios_cli("--generate", "2", "--seed", str(seed))
    assert run.returncode == 0, run.stderr
    assert run.stdout == "\n".join(lines[:2] + [lines[2].rstrip(","), "]"]) + "\n"
    assert "kept 2 of" in run.stderr and "rejected:" in run.stderr


def test_the_test_split_shares_no_configuration_with_the_train_pool():
    """Issue 10 item 2: the test split is never trained on; the train pool is its own seed's draws."""
    vehicles = {split: {json.dumps(json.loads(line.rstrip(","))["vehicles"]) for line in split_lines(split)[1:-1]}
                for split in SPLITS}
    assert vehicles["test"].isdisjoint(vehicles["train"])


@pytest.mark.parametrize("args", [
    ["--generate", "0"], ["--generate", "2", "--seed", "-1"], ["--generate", "2", "--seed", str(2 ** 32)],
    ["--generate", "2", "--learners", "6"], ["--generate", "2", "--out", "/no/such/folder/split.json"],
    ["--generate", "two"]],
    ids=["N-0", "seed-minus-1", "seed-2-32", "learners-6", "out-no-folder", "N-not-a-number"])
def test_bad_generate_arguments_give_one_error_line_and_exit_2(args):
    """`python scenarios.py --generate ...` with a bad argument: exit 2, one `error: ...` line on
    stderr, nothing on stdout, no traceback, before any draw."""
    run = scenarios_cli(*args)
    assert run.returncode == 2 and run.stdout == ""
    assert len(run.stderr.splitlines()) == 1 and run.stderr.startswith("error: ")


def test_the_filters_reject_close_vehicles_colliding_background_and_trivial_draws():
    """rejection(): the first filter a scenario fails, in the module docstring's order."""
    env = E.IntersectionEnv([S.BASE_SCENARIOS[0]], 1)
    close = S.Scenario("close", (S.V("S", 20, "straight", True), S.V("S", 25, "left", False)))
    assert S.rejection(env, close) == ("gap", None)
    # two background cars from S and W going straight reach the centre at the same moment
    crash = S.Scenario("crash", (S.V("E", 70, "right", True), S.V("S", 30, "straight", False),
                                 S.V("W", 30, "straight", False)))
    assert S.background_collides(env, crash) and S.rejection(env, crash) == ("background", None)
    alone = S.Scenario("alone", (S.V("E", 30, "straight", True), S.V("W", 60, "right", False)))
    assert S.rejection(env, alone) == ("trivial", None)
    from test_planner import MERGE
    assert S.rejection(env, MERGE) == (None, "open-loop")
# --- prioritized configuration sampling (train.py --prioritized-scenarios; issue 11 lever c) ----------
def sampler_with_history():
    """Three configurations: 0 failed its 5 episodes (1-5), 1 and 2 succeeded in theirs (6-10, 11-15)."""
    sampler = S.PrioritizedSampler(3)
    for episode in range(1, 16):
        sampler.record((episode - 1) // 5, success=episode > 5, episode=episode)
    return sampler


def test_prioritized_sampler_draws_a_failing_configuration_more_often_than_succeeding_ones():
    """PLR's mix by hand, for episode 16: scores (1, 0, 0) -> ranks (1, 2.5, 2.5) (the tie shares
    its mean rank) -> h = (1, 0.4, 0.4), P_S = (5/9, 2/9, 2/9); staleness 16 - (5, 10, 15) =
    (11, 6, 1), P_C = (11, 6, 1) / 18; P = 0.9 P_S + 0.1 P_C = (0.5611, 0.2333, 0.2056). 3,000
    draws: the failing configuration about 56% of them."""
    sampler = sampler_with_history()
    np.testing.assert_allclose(sampler.probabilities(16), [0.5 + 11 / 180, 0.2 + 6 / 180, 0.2 + 1 / 180])
    rng = np.random.default_rng(0)
    counts = np.bincount([sampler.draw(rng, 16) for _ in range(3000)], minlength=3)
    assert counts[0] > 1.5 * max(counts[1], counts[2]) and abs(counts[0] / 3000 - 0.561) < 0.03


def test_prioritized_sampler_tries_unplayed_configurations_first_and_only_record_changes_it():
    """A configuration with no episode scores as a failure: with nothing played the draw is
    uniform, and once two of three failed and one succeeded, the unplayed one ties with the
    failures. Drawing changes nothing (the same rng state draws the same); the state round-trips."""
    sampler = S.PrioritizedSampler(4)
    np.testing.assert_allclose(sampler.probabilities(1), [0.25] * 4)
    for index, success in [(0, False), (1, False), (2, True)]:
        sampler.record(index, success, index + 1)
    p = sampler.probabilities(4)
    assert p[3] > p[2] and p[0] > p[2] and p[1] > p[2]
    draws = [sampler.draw(np.random.default_rng(7), 4) for _ in range(2)]
    assert draws[0] == draws[1] and np.array_equal(sampler.probabilities(4), p)
    copy = S.PrioritizedSampler(4)
    copy.load_state_dict(sampler.state_dict())
    np.testing.assert_array_equal(copy.probabilities(4), p)


def test_prioritized_sampler_scores_the_last_window_of_episodes_only():
    """Failure rate over the last PLR_WINDOW = 5 episodes: 5 failures then 5 successes score 0,
    like a configuration that always succeeded (the staleness term apart)."""
    sampler = S.PrioritizedSampler(2)
    for episode in range(1, 11):
        sampler.record(0, success=episode > 5, episode=episode)
        sampler.record(1, success=True, episode=episode)
    np.testing.assert_allclose(sampler.probabilities(11), [0.5, 0.5])
