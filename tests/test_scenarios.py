"""Tests for scenarios.py: the 72 configurations of MAPS §4.2 (18 bases x 4 rotations), their
geometry in the env, scenario files and the command line, which runs with env.py alone beside it.
What drew them and decides that they need coordination is tested in tests/test_generator.py."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import env as E
import scenarios as S
from tools.rule import outcome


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
    """A fact of the paper's rotations (§4.2.1): four quarter turns give back the original geometry."""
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
    assert outcome(info_turned) == outcome(info_plain)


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


def test_a_file_may_hold_more_than_five_vehicles_but_not_none(tmp_path):
    """validate(): no cap at N_MAX = 5 (env.py drives every vehicle; the paper's s^M holds 5 of
    them), but a configuration needs a vehicle."""
    eight = [{"approach": a, "distance": d, "turn": "straight", "learner": n < 3}
             for n, (a, d) in enumerate((a, d) for a in E.APPROACHES for d in (10, 40))]
    assert len(S.load_scenarios(write(tmp_path, [{"name": "eight", "vehicles": eight}]))[0].vehicles) == 8
    with pytest.raises(S.ScenarioError, match="'none'.*at least one vehicle"):
        S.load_scenarios(write(tmp_path, [{"name": "none", "vehicles": []}]))


def test_the_72_configurations_round_trip_through_a_json_file(tmp_path):
    """to_json -> file -> load_scenarios gives back every name and vehicle (ints become floats)."""
    configs = S.configurations()
    loaded = S.load_scenarios(write(tmp_path, [S.to_json(c, rotation=c.rotation) for c in configs]))
    assert [(s.name, s.vehicles) for s in loaded] == [(c.name, c.vehicles) for c in configs]
    assert S.load_scenarios(write(tmp_path, [GOOD]))[0].vehicles == (
        S.V("S", 20.0, "straight", True), S.V("E", 5.5, "left", False))


# --- the command line --------------------------------------------------------------------------------
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROJECT = {os.path.splitext(name)[0] for name in os.listdir(ROOT) if name.endswith(".py")} | {
    "tools", "research", "baselines", "benchmarks", "tests"}      # what `import scenarios` may not load but env


def scenarios_cli(*args, cwd=ROOT):
    environment = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "scenarios.py", *args], capture_output=True, text=True, cwd=cwd,
                          env=environment)


def test_the_command_prints_the_72_one_a_line_and_as_json(capsys):
    """`python scenarios.py`: a line per configuration, its name and then each vehicle's approach,
    distance, turn and role; `--json`: the 72 in the shape load_scenarios reads, with base and rotation."""
    assert S.main([]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 72 and [line.split()[0] for line in lines] == [c.name for c in S.configurations()]
    assert lines[0].split()[1:] == ["S", "74.8", "right", "L", "N", "26.3", "straight", "L", "S", "28.1", "left", "L",
                                    "S", "57.2", "straight", "B", "N", "58.7", "right", "B"]
    assert S.main(["--json"]) == 0
    entries = json.loads(capsys.readouterr().out)
    assert entries == [S.to_json(c, base=c.base, rotation=90 * c.rotation) for c in S.configurations()]


def test_the_command_reads_and_validates_a_file(tmp_path, capsys):
    """`--scenarios FILE`: the file's configurations, one a line or (--json) as load_scenarios read them."""
    path = write(tmp_path, [GOOD])
    assert S.main(["--scenarios", str(path)]) == 0
    assert capsys.readouterr().out.split() == ["mine", "S", "20.0", "straight", "L", "E", "5.5", "left", "B"]
    assert S.main(["--scenarios", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == [S.to_json(s) for s in S.load_scenarios(path)]


@pytest.mark.parametrize("args, message", [
    (["--scenarios", "{T}/missing.json"], "{T}/missing.json: cannot read scenarios: [Errno 2] No such file"),
    (["--scenarios", "{T}/bad.json"], "{T}/bad.json: scenario 'mine', vehicle 0: field 'approach'"),
    (["--scenarios", "{T}/latin1.json"], "{T}/latin1.json: cannot read scenarios: not UTF-8 text"),
    (["--generate", "2"], "unrecognized arguments: --generate 2"),
    (["--js"], "unrecognized arguments: --js")],
    ids=["missing", "bad-field", "not-utf-8", "generator-flag", "abbreviated"])
@pytest.mark.slow
def test_bad_input_is_one_error_line_and_exit_2(tmp_path, args, message):
    """A file that cannot be read or validated, or a flag scenarios.py does not take: exit 2, one
    `error: ...` line on stderr, nothing on stdout, no traceback."""
    write(tmp_path, with_vehicle(approach=None)).rename(tmp_path / "bad.json")
    (tmp_path / "latin1.json").write_bytes('[{"name": "café"}]'.encode("latin-1"))
    run = scenarios_cli(*[a.replace("{T}", str(tmp_path)) for a in args])
    assert run.returncode == 2 and run.stdout == ""
    assert len(run.stderr.splitlines()) == 1 and run.stderr.startswith("error: " + message.replace("{T}", str(tmp_path)))


@pytest.mark.slow
def test_scenarios_py_runs_with_env_py_alone_beside_it(tmp_path):
    """Copied into an empty folder with env.py, scenarios.py prints the same lines and JSON, and
    importing it imports nothing else of the project."""
    for name in ("scenarios.py", "env.py"):
        shutil.copy(os.path.join(ROOT, name), tmp_path)
    for args in ([], ["--json"]):
        alone, here = scenarios_cli(*args, cwd=tmp_path), scenarios_cli(*args)
        assert alone.returncode == 0 and alone.stdout == here.stdout and alone.stdout, alone.stderr
    loaded = subprocess.run([sys.executable, "-c", "import json, sys, scenarios; print(json.dumps(sorted(sys.modules)))"],
                            capture_output=True, text=True, cwd=tmp_path,
                            env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert loaded.returncode == 0, loaded.stderr
    assert sorted(set(json.loads(loaded.stdout)) & PROJECT) == ["env", "scenarios"]
