"""Tests for tools/generator.py: the configurations that need coordination (MAPS §4.2.2: solvable,
solved by no simple behaviour) re-checked from the committed files, the filter table, the
generator and the splits, canonical forms."""

import json
import os
from dataclasses import replace
import subprocess
import sys

import numpy as np
import pytest

import env as E
import scenarios as S
import vector_env as VE
from tools import coordination as C
from tools import generator as G


def write(tmp_path, data):
    path = tmp_path / "scenarios.json"
    path.write_text(json.dumps(data))
    return path


# --- configurations that need coordination (§4.2.2) -----------------------------------------------
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the committed sets and their commands: python -m tools.generator --generate N --seed S --out FILE
SPLITS = {"test": ("splits/test.json", 200, 1000), "train": ("splits/train.json", 1000, 0)}
THE_72 = "splits/72.json"       # python -m tools.generator --bases 18 --seed 72 --out splits/72.json
CROWDED = "splits/crowded.json"  # python -m tools.generator --generate 100 --seed 3000 --vehicles 6-8 --out ...


def generator_cli(*args):
    return subprocess.run([sys.executable, "-m", "tools.generator", *args], capture_output=True, text=True, cwd=ROOT)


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
        assert scenario.vehicles == G.draw(draw_seed, record["draw"], 3).vehicles
    assert G.cheap_rejections([scenario]) == [""]
    found = C.examine(scenario, 3)
    assert found.simple is None and found.successes == record["joint_successes"] > 0
    assert record["chance"] == float(f"{found.successes / 2 ** 30:.4g}")
    env = E.IntersectionEnv([scenario], 3)
    assert C.run_episode(env, C.open_loop(record["plan"]), scenario)["success"]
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


@pytest.mark.parametrize("name", ["s01-r0", "s18-r270"])
@pytest.mark.slow
def test_a_configuration_of_the_72_needs_coordination_when_re_checked_from_its_json(tmp_path, name):
    """Every filter on two of the 72 (`python -m tools.generator` re-checks all 72)."""
    recheck(tmp_path, next(e for e in records(THE_72) if e["name"] == name))


@pytest.mark.parametrize("split, entry", [("test", 0), ("test", -1), ("train", 0)])
@pytest.mark.slow
def test_a_configuration_of_a_split_needs_coordination_when_re_checked_from_its_json(tmp_path, split, entry):
    """Every filter on the first and last of the test split and the first of the train split, each
    the draw it names (`python -m tools.generator --scenarios FILE` re-checks a whole file)."""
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
def test_the_filter_table_names_what_rejects_a_configuration_and_exits_1(tmp_path, capsys):
    """`python -m tools.generator --scenarios FILE`: one row per configuration and the counts; a
    configuration a simple behaviour solves is named with it, and the exit status is 1."""
    trivial = S.Scenario("alone", (S.V("E", 30, "straight", True), S.V("W", 60, "right", True),
                                   S.V("N", 60, "right", True), S.V("S", 70, "right", False)))
    path = write(tmp_path, [records(SPLITS["test"][0])[0], S.to_json(trivial)])
    assert G.main(["--scenarios", str(path)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith(records(SPLITS["test"][0])[0]["name"]) and " simple " in out[2]
    assert out[-1].startswith("need coordination (k=3): 1/2; rejected: 0 gap, 0 background, 1 simple, 0 unsolvable")


# --- generated configurations and the splits ------------------------------------------------------
def test_a_draw_is_five_vehicles_in_the_paper_ranges_with_the_first_3_learning():
    """Module docstring (§4.2.3 ranges): approach N/E/S/W, a turn, 0-75 m on a 0.1 m grid; draws
    of one seed differ, and each draw is the same every time."""
    draws = [G.draw(7, d) for d in range(50)]
    assert G.draw(7, 3) == draws[3] and len({d.vehicles for d in draws}) == 50
    for d in draws:
        assert [v.learner for v in d.vehicles] == [True, True, True, False, False]
        for v in d.vehicles:
            assert v.approach in E.APPROACHES and v.turn in E.TURNS
            assert 0 <= v.distance <= 75 and round(v.distance * 10) == v.distance * 10


def test_a_crowded_draw_is_6_to_8_vehicles_and_the_paper_draws_are_unchanged():
    """--vehicles 6-8: a count uniform on 6..8, then the vehicles, the first 3 learning; the
    default's draws (five vehicles, no count drawn) are those the splits were made with."""
    draws = [G.draw(7, d, 3, (6, 8)) for d in range(60)]
    assert {len(d.vehicles) for d in draws} == {6, 7, 8}
    assert all([v.learner for v in d.vehicles] == [True] * 3 + [False] * (len(d.vehicles) - 3) for d in draws)
    assert G.draw(7, 3) == G.draw(7, 3, 3, (5, 5)) and len(G.draw(7, 3).vehicles) == 5


def test_the_crowded_split_needs_coordination_with_6_to_8_vehicles_and_its_plans_succeed():
    """splits/crowded.json (`--generate 100 --seed 3000 --vehicles 6-8`): each configuration has
    6 to 8 vehicles, 3 learners, a chance floor below 1 and a plan that succeeds when played on
    the vector env (every vehicle driven, bit for bit highway-env's)."""
    entries = records(CROWDED)
    assert len(entries) == 100 and {len(e["vehicles"]) for e in entries} == {6, 7, 8}
    assert all(sum(v["learner"] for v in e["vehicles"]) == 3 and e["chance"] < 1 for e in entries)
    scenarios = S.load_scenarios(os.path.join(ROOT, CROWDED))
    actions = np.full((len(entries), E.MAX_STEPS, 3), E.ACCELERATE)
    for n, e in enumerate(entries):
        actions[n, :C.SEQUENCE_LENGTH] = np.array([C.plan_actions(p) for p in e["plan"]]).T
    assert VE.play_actions(scenarios, 3, actions)["success"].all()


@pytest.mark.slow
def test_the_crowded_split_is_the_output_of_its_command_on_a_prefix():
    """`--generate 1 --seed 3000 --vehicles 6-8` prints splits/crowded.json's first configuration."""
    lines = lines_of(CROWDED)
    run = generator_cli("--generate", "1", "--seed", "3000", "--vehicles", "6-8")
    assert run.returncode == 0, run.stderr
    assert run.stdout == "\n".join([lines[0], lines[1].rstrip(","), "]"]) + "\n"


@pytest.mark.parametrize("split", SPLITS)
@pytest.mark.slow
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
    run = generator_cli("--generate", "1", "--seed", str(seed))
    assert run.returncode == 0, run.stderr
    assert run.stdout == "\n".join([lines[0], lines[1].rstrip(","), "]"]) + "\n"
    assert "kept 1 of" in run.stderr and "rejected:" in run.stderr


@pytest.mark.parametrize("path", [THE_72, SPLITS["test"][0], SPLITS["train"][0]])
def test_the_rejection_counts_beside_a_file_add_up(path):
    """FILE.counts.json: the command, and every draw is kept or rejected by one filter; the simple
    behaviours' counts add up to the simple filter's."""
    with open(os.path.join(ROOT, G.counts_path(path))) as f:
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
    run = generator_cli("--generate", "1", "--seed", str(seed), "--all-classes")
    assert run.returncode == 0, run.stderr
    assert run.stdout == "\n".join([lines[0], lines[1].rstrip(","), "]"]) + "\n"
    with open(os.path.join(ROOT, G.counts_path(path))) as f:
        counts = json.load(f)
    assert counts["command"].endswith(f"--all-classes --out {path}") and counts["kept"] == size
    assert counts["rejected"]["gap"] + counts["rejected"]["background"] + size == counts["draws"]
    assert counts["draws"] == entries[-1]["draw"] + 1
    labels = [e["class"] for e in entries]
    assert {c: labels.count(c) for c in G.CLASSES} == {c: counts["classes"][c] for c in G.CLASSES}
    assert sum(counts["classes"]["by behaviour"].values()) == labels.count("simple")
    assert all(("plan" in e) == (e["class"] == "coordination") for e in entries)
    assert all((e.get("solved_by") is not None) == (e["class"] == "simple") for e in entries)
    assert {c: len(group) for c, group in G.by_class(os.path.join(ROOT, path)).items()} == \
        {c: counts["classes"][c] for c in G.CLASSES}
    test = S.load_scenarios(os.path.join(ROOT, SPLITS["test"][0]))
    assert G.shared_configurations(S.load_scenarios(os.path.join(ROOT, path)), test) == 0


@pytest.mark.slow
def test_a_fresh_configuration_is_what_its_label_says_when_re_checked(tmp_path):
    """The first of each class of splits/fresh.json, read back through load_scenarios: a simple one
    is solved in env.IntersectionEnv by every learner taking the behaviour it names; one that needs
    coordination passes every filter (recheck); for an unsolvable one no simple behaviour and no
    joint plan succeeds."""
    entries = records(FRESH[0])
    first = {c: next(e for e in entries if e["class"] == c) for c in G.CLASSES}
    simple = S.load_scenarios(write(tmp_path, [first["simple"]]))[0]
    assert C.run_episode(E.IntersectionEnv([simple], 3), C.behaviour_policy(first["simple"]["solved_by"]),
                         simple)["success"]
    recheck(tmp_path, first["coordination"], draw_seed=FRESH[2])
    unsolvable = S.load_scenarios(write(tmp_path, [first["unsolvable"]]))[0]
    assert G.cheap_rejections([unsolvable]) == [""]
    found = C.examine(unsolvable, 3)
    assert found.simple is None and found.plan is None


def test_by_class_needs_a_labelled_file(tmp_path):
    """by_class reads a file --all-classes wrote; a split of configurations that need coordination
    (no "class") is one clear error."""
    with pytest.raises(S.ScenarioError, match="has no class"):
        G.by_class(os.path.join(ROOT, SPLITS["test"][0]))


def test_the_test_split_shares_no_configuration_with_the_train_split_or_the_72():
    """The test split is never trained on: no configuration of it is one of the train split or
    of the 72 in any rotation, mirror image or order of vehicles (canonical forms)."""
    test = S.load_scenarios(os.path.join(ROOT, SPLITS["test"][0]))
    assert G.shared_configurations(S.load_scenarios(os.path.join(ROOT, SPLITS["train"][0])), test) == 0
    assert G.shared_configurations(S.configurations(), test) == 0


def test_a_copy_turned_mirrored_or_reordered_is_the_same_configuration():
    """canonical: a rotation, the mirror image (E and W swap, and left and right turns) and another
    order of the learners or of the background are one configuration; another role is not."""
    base = G.draw(1000, 36)
    v = base.vehicles
    mirrored = S.Scenario("m", tuple(S.Vehicle(G.MIRROR[x.approach], x.distance, G.MIRROR_TURN[x.turn], x.learner)
                                     for x in v))
    copies = [S.rotate(base, 3), mirrored, S.rotate(mirrored, 1),
              S.Scenario("order", (v[2], v[0], v[1], v[4], v[3]))]
    assert all(G.canonical(c) == G.canonical(base) for c in copies)
    swapped = S.Scenario("roles", (v[0], v[1], replace(v[2], learner=False), replace(v[3], learner=True), v[4]))
    assert G.canonical(swapped) != G.canonical(base)
    assert G.shared_configurations(copies + [swapped], [base]) == 4


@pytest.mark.parametrize("args", [
    ["--generate", "0"], ["--generate", "2", "--seed", "-1"], ["--generate", "2", "--seed", str(2 ** 32)],
    ["--generate", "2", "--bases", "2"], ["--generate", "2", "--out", "/no/such/folder/split.json"],
    ["--generate", "two"], ["--bases", "0"], ["--scenarios", "/no/such/file.json"], ["--bases", "2", "--all-classes"],
    ["--generate", "2", "--all-classes", "--five-learners"], ["--generate", "2", "--vehicles", "2"],
    ["--generate", "2", "--vehicles", "8-6"], ["--generate", "2", "--vehicles", "six"], ["--bases", "2", "--vehicles", "6"]],
    ids=["N-0", "seed-minus-1", "seed-2-32", "generate-and-bases", "out-no-folder", "N-not-a-number",
         "bases-0", "scenarios-missing", "all-classes-bases", "all-classes-five", "vehicles-2", "vehicles-8-6",
         "vehicles-six", "vehicles-bases"])
@pytest.mark.slow
def test_bad_generator_arguments_give_one_error_line_and_exit_2(args):
    """`python -m tools.generator --generate ...` with a bad argument: exit 2, one `error: ...` line on
    stderr, nothing on stdout, no traceback, before any draw."""
    run = generator_cli(*args)
    assert run.returncode == 2 and run.stdout == ""
    assert len(run.stderr.splitlines()) == 1 and run.stderr.startswith("error: ")


def test_the_filters_reject_close_vehicles_colliding_background_and_simple_behaviours():
    """rejection(): the first filter a scenario fails, in the module docstring's order, and the
    simple behaviour that solves it."""
    close = S.Scenario("close", (S.V("S", 20, "straight", True), S.V("S", 25, "left", True),
                                 S.V("N", 30, "left", True), S.V("E", 30, "left", False)))
    assert G.rejection(close)[0] == "gap"
    # two background cars from S and W going straight reach the centre at the same moment
    crash = S.Scenario("crash", (S.V("E", 70, "right", True), S.V("N", 70, "right", True),
                                 S.V("W", 70, "right", True), S.V("S", 30, "straight", False),
                                 S.V("W", 30, "straight", False)))
    assert G.background_collides([crash]) == [True] and G.rejection(crash)[0] == "background"
    alone = S.Scenario("alone", (S.V("E", 30, "straight", True), S.V("W", 60, "right", True),
                                 S.V("N", 60, "right", True), S.V("S", 70, "right", False)))
    assert G.rejection(alone)[:2] == ("simple", "keep-speed-A")
