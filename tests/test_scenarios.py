"""Tests for scenarios.py: the 72 configurations of MAPS §4.2 (18 bases x 4 rotations), their
geometry in the env, scenario files, the configurations that need coordination (§4.2.2: solvable,
solved by no simple behaviour) re-checked from the committed files, the generator and the splits."""

import json
import os
from dataclasses import replace
import subprocess
import sys

import numpy as np
import pytest


import coordination as C
import env as E
import scenarios as S
import vector_env as VE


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


# --- configurations that need coordination (§4.2.2) -----------------------------------------------
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the committed sets and their commands: python scenarios.py --generate N --seed S --out FILE
SPLITS = {"test": ("splits/test.json", 200, 1000), "train": ("splits/train.json", 1000, 0)}
THE_72 = "splits/72.json"       # python scenarios.py --bases 18 --seed 72 --out splits/72.json


def scenarios_cli(*args):
    return subprocess.run([sys.executable, os.path.join(ROOT, "scenarios.py"), *args],
                          capture_output=True, text=True, cwd=ROOT)


def lines_of(path):
    with open(os.path.join(ROOT, path)) as f:
        return f.read().splitlines()


def records(path):
    return [json.loads(line.rstrip(",")) for line in lines_of(path)[1:-1]]


def recheck(tmp_path, record, draw_seed=None):
    """Every filter on a committed configuration, read back through load_scenarios: no vehicles
    closer than 10 m on one approach, background alone safe, no simple behaviour succeeds with 3
    learners, the joint search finds as many successful joint plans as the file says, its plan
    succeeds when replayed in env.IntersectionEnv, and the 5-learner check gives the file's answer."""
    scenario = S.load_scenarios(write(tmp_path, [record]))[0]
    if draw_seed is not None:
        assert scenario.vehicles == S.draw(draw_seed, record["draw"], 3).vehicles
    assert S.cheap_rejections([scenario]) == [""]
    found = C.examine(scenario, 3)
    assert found.simple is None and found.successes == record["joint_successes"] > 0
    assert record["chance"] == float(f"{found.successes / 2 ** 30:.4g}")
    env = E.IntersectionEnv([scenario], 3)
    assert S.run_episode(env, C.open_loop(record["plan"]), scenario)["success"]
    assert C.examine(scenario, 5, known=found).simple == record["simple_5"]


def test_the_72_are_the_committed_configurations_with_their_plans():
    """splits/72.json holds the 72 of configurations() in order, each with its base, rotation,
    draw and plan; the four rotations of a base share its draw."""
    entries = records(THE_72)
    assert [(e["name"], e["base"], e["rotation"]) for e in entries] == \
        [(c.name, c.base, 90 * c.rotation) for c in S.configurations()]
    loaded = S.load_scenarios(os.path.join(ROOT, THE_72))
    assert [s.vehicles for s in loaded] == [c.vehicles for c in S.configurations()]
    assert all(len(e["plan"]) == 3 and all(len(p) == C.SEQUENCE_LENGTH for p in e["plan"]) for e in entries)
    assert all(len({e["draw"] for e in entries[i:i + 4]}) == 1 for i in range(0, 72, 4))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["s01-r0", "s18-r270"])
def test_a_configuration_of_the_72_needs_coordination_when_re_checked_from_its_json(tmp_path, name):
    """Every filter on two of the 72 (`python scenarios.py` re-checks all 72)."""
    recheck(tmp_path, next(e for e in records(THE_72) if e["name"] == name))


@pytest.mark.slow
@pytest.mark.parametrize("split, entry", [("test", 0), ("test", -1), ("train", 0)])
def test_a_configuration_of_a_split_needs_coordination_when_re_checked_from_its_json(tmp_path, split, entry):
    """Every filter on the first and last of the test split and the first of the train split, each
    the draw it names (`python scenarios.py --scenarios FILE` re-checks a whole file)."""
    recheck(tmp_path, records(SPLITS[split][0])[entry], draw_seed=SPLITS[split][2])


@pytest.mark.slow
def test_every_committed_plan_succeeds_when_played():
    """Every configuration of the 72 and of both splits with its committed plan, all in one
    vector_env batch (bit for bit env.IntersectionEnv; the generator replayed each in the env)."""
    entries = records(THE_72) + records(SPLITS["test"][0]) + records(SPLITS["train"][0])
    scenarios = [S.Scenario(e["name"], tuple(S.V(**v) for v in e["vehicles"])) for e in entries]
    actions = np.full((len(entries), E.MAX_STEPS, 3), E.ACCELERATE)
    for n, e in enumerate(entries):
        actions[n, :C.SEQUENCE_LENGTH] = np.array([C.plan_actions(p) for p in e["plan"]]).T
    assert VE.play_actions(scenarios, 3, actions)["success"].all()


@pytest.mark.slow
def test_rule_policy_drives_every_rotation_of_a_base_scenario_the_same_way():
    """§4.2.1: a rotation changes only the approach directions, so the rule policy must give the
    same outcome and the same per-learner travel times at 0, 90, 180 and 270 degrees (6 of the
    18 bases; the generator checks every rotation of every base)."""
    env = E.IntersectionEnv(S.configurations(), 3)
    for base in S.BASE_SCENARIOS[::3]:
        runs = [S.run_episode(env, S.rule_policy, S.rotate(base, k)) for k in range(4)]
        for info in runs[1:]:
            assert info["success"] == runs[0]["success"], base.name
            assert info["travel_time"].tolist() == runs[0]["travel_time"].tolist(), base.name


@pytest.mark.slow
def test_the_filter_table_names_what_rejects_a_configuration_and_exits_1(tmp_path, capsys):
    """`python scenarios.py --scenarios FILE`: one row per configuration and the counts; a
    configuration a simple behaviour solves is named with it, and the exit status is 1."""
    trivial = S.Scenario("alone", (S.V("E", 30, "straight", True), S.V("W", 60, "right", True),
                                   S.V("N", 60, "right", True), S.V("S", 70, "right", False)))
    path = write(tmp_path, [records(SPLITS["test"][0])[0], S.to_json(trivial)])
    assert S.main(["--scenarios", str(path)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith(records(SPLITS["test"][0])[0]["name"]) and " simple " in out[2]
    assert out[-1].startswith("need coordination (k=3): 1/2; rejected: 0 gap, 0 background, 1 simple, 0 unsolvable")


# --- generated configurations and the splits ------------------------------------------------------
def test_a_draw_is_five_vehicles_in_the_paper_ranges_with_the_first_3_learning():
    """Module docstring (§4.2.3 ranges): approach N/E/S/W, a turn, 0-75 m on a 0.1 m grid; draws
    of one seed differ, and each draw is the same every time."""
    draws = [S.draw(7, d) for d in range(50)]
    assert S.draw(7, 3) == draws[3] and len({d.vehicles for d in draws}) == 50
    for d in draws:
        assert [v.learner for v in d.vehicles] == [True, True, True, False, False]
        for v in d.vehicles:
            assert v.approach in E.APPROACHES and v.turn in E.TURNS
            assert 0 <= v.distance <= 75 and round(v.distance * 10) == v.distance * 10


@pytest.mark.slow
@pytest.mark.parametrize("split", SPLITS)
def test_a_split_file_is_the_output_of_its_command_on_a_prefix(split):
    """Each split holds its configurations with 3 learners, in draw order; `--generate 1 --seed S`
    prints the file's first configuration byte for byte (the generator keeps draws in order, so
    a prefix is cheap to redo)."""
    path, size, seed = SPLITS[split]
    lines = lines_of(path)
    assert lines[0] == "[" and lines[-1] == "]" and len(lines) == size + 2
    entries = records(path)
    assert len({r["name"] for r in entries}) == size and all(r["name"].startswith(f"g{seed}-") for r in entries)
    assert all(sum(v["learner"] for v in r["vehicles"]) == 3 for r in entries)
    assert [r["draw"] for r in entries] == sorted(r["draw"] for r in entries)
    run = scenarios_cli("--generate", "1", "--seed", str(seed))
    assert run.returncode == 0, run.stderr
    assert run.stdout == "\n".join([lines[0], lines[1].rstrip(","), "]"]) + "\n"
    assert "kept 1 of" in run.stderr and "rejected:" in run.stderr


@pytest.mark.parametrize("path", [THE_72, SPLITS["test"][0], SPLITS["train"][0]])
def test_the_rejection_counts_beside_a_file_add_up(path):
    """FILE.counts.json: the command, and every draw is kept or rejected by one filter; the simple
    behaviours' counts add up to the simple filter's."""
    with open(os.path.join(ROOT, S.counts_path(path))) as f:
        counts = json.load(f)
    entries = records(path)
    assert counts["command"].endswith(f"--out {path}") and counts["kept"] == len(entries)
    per_draw = 4 if path == THE_72 else 1
    assert counts["draws"] == entries[-1]["draw"] + 1
    rejected = counts["rejected"]
    assert sum(v for k, v in rejected.items() if k != "by behaviour") + len(entries) // per_draw == counts["draws"]
    assert sum(rejected["by behaviour"].values()) == rejected["simple"] + rejected["simple with 5 learners"]


FRESH = ("splits/fresh.json", 1000, 2000)   # --generate 1000 --seed 2000 --all-classes --out splits/fresh.json


@pytest.mark.slow
def test_the_fresh_set_keeps_every_draw_past_the_cheap_filters_each_labelled():
    """--all-classes: every draw in order that passes the gap and background filters is kept, with
    its class; the counts add up (each draw kept or rejected by a cheap filter, the labels
    counted, the simple ones' behaviours too); `--generate 1 --seed 2000 --all-classes` prints the
    file's first configuration byte for byte; none is a configuration of the test split."""
    path, size, seed = FRESH
    lines, entries = lines_of(path), records(path)
    assert len(entries) == size and [e["draw"] for e in entries] == sorted(e["draw"] for e in entries)
    run = scenarios_cli("--generate", "1", "--seed", str(seed), "--all-classes")
    assert run.returncode == 0, run.stderr
    assert run.stdout == "\n".join([lines[0], lines[1].rstrip(","), "]"]) + "\n"
    with open(os.path.join(ROOT, S.counts_path(path))) as f:
        counts = json.load(f)
    assert counts["command"].endswith(f"--all-classes --out {path}") and counts["kept"] == size
    assert counts["rejected"]["gap"] + counts["rejected"]["background"] + size == counts["draws"]
    assert counts["draws"] == entries[-1]["draw"] + 1
    labels = [e["class"] for e in entries]
    assert {c: labels.count(c) for c in S.CLASSES} == {c: counts["classes"][c] for c in S.CLASSES}
    assert sum(counts["classes"]["by behaviour"].values()) == labels.count("simple")
    assert all(("plan" in e) == (e["class"] == "coordination") for e in entries)
    assert all((e.get("solved_by") is not None) == (e["class"] == "simple") for e in entries)
    assert {c: len(group) for c, group in S.by_class(os.path.join(ROOT, path)).items()} == \
        {c: counts["classes"][c] for c in S.CLASSES}
    test = S.load_scenarios(os.path.join(ROOT, SPLITS["test"][0]))
    assert S.shared_configurations(S.load_scenarios(os.path.join(ROOT, path)), test) == 0


@pytest.mark.slow
def test_a_fresh_configuration_is_what_its_label_says_when_re_checked(tmp_path):
    """The first of each class of splits/fresh.json, read back through load_scenarios: a simple one
    is solved in env.IntersectionEnv by every learner taking the behaviour it names; one that needs
    coordination passes every filter (recheck); for an unsolvable one no simple behaviour and no
    joint plan succeeds."""
    entries = records(FRESH[0])
    first = {c: next(e for e in entries if e["class"] == c) for c in S.CLASSES}
    simple = S.load_scenarios(write(tmp_path, [first["simple"]]))[0]
    assert S.run_episode(E.IntersectionEnv([simple], 3), C.behaviour_policy(first["simple"]["solved_by"]),
                         simple)["success"]
    recheck(tmp_path, first["coordination"], draw_seed=FRESH[2])
    unsolvable = S.load_scenarios(write(tmp_path, [first["unsolvable"]]))[0]
    assert S.cheap_rejections([unsolvable]) == [""]
    found = C.examine(unsolvable, 3)
    assert found.simple is None and found.plan is None


def test_by_class_needs_a_labelled_file(tmp_path):
    """by_class reads a file --all-classes wrote; a split of configurations that need coordination
    (no "class") is one clear error."""
    with pytest.raises(S.ScenarioError, match="has no class"):
        S.by_class(os.path.join(ROOT, SPLITS["test"][0]))


def test_the_test_split_shares_no_configuration_with_the_train_split_or_the_72():
    """The test split is never trained on: no configuration of it is one of the train split or
    of the 72 in any rotation, mirror image or order of vehicles (canonical forms)."""
    test = S.load_scenarios(os.path.join(ROOT, SPLITS["test"][0]))
    assert S.shared_configurations(S.load_scenarios(os.path.join(ROOT, SPLITS["train"][0])), test) == 0
    assert S.shared_configurations(S.configurations(), test) == 0


def test_a_copy_turned_mirrored_or_reordered_is_the_same_configuration():
    """canonical: a rotation, the mirror image (E and W swap, and left and right turns) and another
    order of the learners or of the background are one configuration; another role is not."""
    base = S.draw(1000, 36)
    v = base.vehicles
    mirrored = S.Scenario("m", tuple(S.Vehicle(S.MIRROR[x.approach], x.distance, S.MIRROR_TURN[x.turn], x.learner)
                                     for x in v))
    copies = [S.rotate(base, 3), mirrored, S.rotate(mirrored, 1),
              S.Scenario("order", (v[2], v[0], v[1], v[4], v[3]))]
    assert all(S.canonical(c) == S.canonical(base) for c in copies)
    swapped = S.Scenario("roles", (v[0], v[1], replace(v[2], learner=False), replace(v[3], learner=True), v[4]))
    assert S.canonical(swapped) != S.canonical(base)
    assert S.shared_configurations(copies + [swapped], [base]) == 4


@pytest.mark.slow
@pytest.mark.parametrize("args", [
    ["--generate", "0"], ["--generate", "2", "--seed", "-1"], ["--generate", "2", "--seed", str(2 ** 32)],
    ["--generate", "2", "--bases", "2"], ["--generate", "2", "--out", "/no/such/folder/split.json"],
    ["--generate", "two"], ["--bases", "0"], ["--scenarios", "/no/such/file.json"], ["--bases", "2", "--all-classes"],
    ["--generate", "2", "--all-classes", "--five-learners"]],
    ids=["N-0", "seed-minus-1", "seed-2-32", "generate-and-bases", "out-no-folder", "N-not-a-number",
         "bases-0", "scenarios-missing", "all-classes-bases", "all-classes-five"])
def test_bad_generator_arguments_give_one_error_line_and_exit_2(args):
    """`python scenarios.py --generate ...` with a bad argument: exit 2, one `error: ...` line on
    stderr, nothing on stdout, no traceback, before any draw."""
    run = scenarios_cli(*args)
    assert run.returncode == 2 and run.stdout == ""
    assert len(run.stderr.splitlines()) == 1 and run.stderr.startswith("error: ")


def test_the_filters_reject_close_vehicles_colliding_background_and_simple_behaviours():
    """rejection(): the first filter a scenario fails, in the module docstring's order, and the
    simple behaviour that solves it."""
    close = S.Scenario("close", (S.V("S", 20, "straight", True), S.V("S", 25, "left", True),
                                 S.V("N", 30, "left", True), S.V("E", 30, "left", False)))
    assert S.rejection(close)[0] == "gap"
    # two background cars from S and W going straight reach the centre at the same moment
    crash = S.Scenario("crash", (S.V("E", 70, "right", True), S.V("N", 70, "right", True),
                                 S.V("W", 70, "right", True), S.V("S", 30, "straight", False),
                                 S.V("W", 30, "straight", False)))
    assert S.background_collides([crash]) == [True] and S.rejection(crash)[0] == "background"
    alone = S.Scenario("alone", (S.V("E", 30, "straight", True), S.V("W", 60, "right", True),
                                 S.V("N", 60, "right", True), S.V("S", 70, "right", False)))
    assert S.rejection(alone)[:2] == ("simple", "keep-speed-A")


# --- prioritized configuration sampling (train.py --prioritized-scenarios) ------------------------------
def sampler_with_history():
    """Three configurations: 0 failed its 5 episodes (1-5), 1 and 2 succeeded in theirs (6-10, 11-15)."""
    sampler = S.PrioritizedSampler(3)
    for episode in range(1, 16):
        sampler.record((episode - 1) // 5, success=episode > 5, episode=episode)
    return sampler


@pytest.mark.slow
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
