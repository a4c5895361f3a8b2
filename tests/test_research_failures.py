"""Tests for research/failures.py, the per-configuration failure table: each configuration played
once, its outcome and the vehicles that crashed, and the table rendered from the records; end to
end on a smoke run and 3 of the 72 in a scratch folder."""
import json

import numpy as np
import pytest

import env as E
import scenarios as S
from conftest import assert_same
from evaluate import evaluate, load_policy, make_env
from research import experiments as X
from research import failures as F

L, B = True, False
FREE = S.Scenario("free", (S.V("N", 40, "straight", L), S.V("S", 40, "straight", L), S.V("E", 40, "right", L)))
# the first learner brakes and the background behind it on the same lane holds 20 m/s; the fourth
# learner is left out with 3 learners, so the background is the env's fourth car but the scenario's fifth
REAR_END = S.Scenario("stop-rear-end", (S.V("N", 30, "straight", L), S.V("S", 75, "straight", L),
                                        S.V("E", 75, "right", L), S.V("W", 75, "left", L), S.V("N", 55, "straight", B)))
STOPPED = S.Scenario("stop", (S.V("N", 75, "straight", L), S.V("S", 75, "straight", L), S.V("E", 75, "right", L)))


def brake_or_go(obs, env):
    """Every learner decelerates in a configuration named stop..., else accelerates."""
    return np.full(env.n_learners, E.DECELERATE if env.scenario.name.startswith("stop") else E.ACCELERATE)


def test_each_configuration_once_its_outcome_and_the_crashed_vehicles_by_scenario_index(monkeypatch):
    """Accelerating through a free crossing succeeds, braking in front of a background vehicle is
    a rear-end collision of learner 0 and background 4 (the dropped learner 3 counts in the
    index), braking far out a time-out (MAX_STEPS cut to 6); the counts are evaluate.evaluate's."""
    monkeypatch.setattr(E, "MAX_STEPS", 6)
    scenarios = [FREE, REAR_END, STOPPED]
    records, metrics = F.outcomes(E.IntersectionEnv(scenarios, 3), brake_or_go)
    assert records == {
        "free": {"outcome": "success", "steps": 4, "crashed": []},
        "stop-rear-end": {"outcome": "collision", "steps": 3, "crashed": [
            {"index": 0, "approach": "N", "turn": "straight", "learner": True, "distance": 30.0, "with": [4]},
            {"index": 4, "approach": "N", "turn": "straight", "learner": False, "distance": 55.0, "with": [0]}]},
        "stop": {"outcome": "timeout", "steps": 6, "crashed": []}}
    assert_same(X.brief(metrics), X.brief(evaluate(E.IntersectionEnv(scenarios, 3), brake_or_go, None, 0, each=True)))
    assert (metrics["collisions"], metrics["timeouts"]) == (1, 1)
    assert [F.cell(records[s.name]) for s in scenarios] == ["ok", "C: L0 N-straight x B4 N-straight", "T"]
    assert F.scenario_indices(REAR_END, 3) == [0, 1, 2, 4] and F.scenario_indices(REAR_END, 5) == [0, 1, 2, 3, 4]


def car(index, approach, turn, learner, distance=50.0, touched=()):
    return {"index": index, "approach": approach, "turn": turn, "learner": learner, "distance": distance,
            "with": list(touched)}


def test_a_movement_pair_reads_the_same_in_every_rotation_and_either_order():
    """A learner from N turning left and a background from E (on the learner's left: N -> E is a
    quarter turn) going straight, turned by 90 degrees and swapped: one pair. On one approach, which
    started behind."""
    a, b = car(0, "N", "left", True), car(3, "E", "straight", False)
    turned = [car(0, "E", "left", True), car(3, "S", "straight", False)]
    said = "learner left x background straight, the background from the learner's left"
    assert F.movement_pair(a, b) == F.movement_pair(b, a) == F.movement_pair(*turned) == said
    assert F.movement_pair(car(1, "W", "straight", True), car(2, "E", "right", True)) == \
        "learner right x learner straight, the second from the opposite approach"
    rear_end = [car(0, "W", "left", True, 51.8), car(4, "W", "left", False, 69.9)]     # s03-r0's learner 0, background 4
    assert F.movement_pair(*rear_end) == F.movement_pair(*rear_end[::-1]) == \
        "learner left x background left, the background on the same approach, behind the learner"
    assert F.kind(b, a) == "learner-background"


def records_of(cells):
    """A run's outcomes from {configuration: ("success" | "timeout" | [crashed cars])}."""
    return {name: {"outcome": c if isinstance(c, str) else "collision", "steps": 5, "crashed": [] if isinstance(c, str)
                   else c} for name, c in cells.items()}


def test_the_table_puts_the_most_failed_configurations_first_and_the_summary_counts_them():
    """Two seeds, three configurations: s02-r0 failed by both, s01-r90 by one (a time-out), s01-r0
    by none; the summary counts them, the collisions' pairs, the failures where a background
    vehicle starts behind a learner (s01's B4 behind L1 from N, B3 behind L2 from S) and per base."""
    crash = [car(1, "N", "left", True, touched=[4]), car(4, "S", "straight", False, touched=[1])]
    pile = [car(0, "W", "right", True, touched=[1]), car(1, "N", "straight", True, touched=[0, 2]),
            car(2, "E", "left", True, touched=[1])]     # two collisions at once: 0 with 1, 1 with 2
    run = lambda cells, sr: {"run": "runs/x", "training": {"success_last_500": 0.5},
                             "metrics": {"episodes": 3, "success_rate": sr, "collisions": 1,
                                         "timeouts": sum(c == "timeout" for c in cells.values())},
                             "outcomes": records_of(cells)}
    named = {c.name: S.to_json(c) for c in S.configurations()}
    data = {"command": "python -m research.failures --seeds 42 1",
            "configurations": [named[name] for name in ("s01-r0", "s01-r90", "s02-r0")],
            "runs": {"42": run({"s01-r0": "success", "s01-r90": "timeout", "s02-r0": crash}, 1 / 3),
                     "1": run({"s01-r0": "success", "s01-r90": "success", "s02-r0": pile}, 2 / 3)}}
    assert F.table_lines(data)[2:] == [
        "| s02-r0 | 2 | – | C: L1 N-left x B4 S-straight | C: L0 W-right x L1 N-straight; L1 N-straight x L2 E-left |",
        "| s01-r90 | 1 | B4 behind L1, B3 behind L2 | T | ok |", "| s01-r0 | 0 | B4 behind L1, B3 behind L2 | ok | ok |"]
    summary = "\n".join(F.summary_lines(data))
    assert "| 42 | 33.3% (1 of 3) | 1 | 1 | 50.0% |" in summary and "| 1 | 66.7% (2 of 3) | 1 | 0 | 50.0% |" in summary
    assert "Failed by every seed: 1 of 3 (s02-r0). Failed by no seed: 1. Failed by some seeds only: 1." in summary
    assert "2 of the 3 start a background vehicle behind a learner on its approach (it holds 20 m/s and reacts to " \
        "nobody): the seeds fail 25% of their episodes, and 100% of the others'." in summary      # 1 of 4, 2 of 2
    assert "2 collisions over the seeds, 1 of them of three or more vehicles; 3 pairs of vehicles" in summary
    assert "| learner-learner | 2 |" in summary and "| learner-background | 1 |" in summary
    assert "| learner left x background straight, the background from the opposite approach | 1 | 1 |" in summary
    assert "0 of the 3 pairs are a background vehicle and the learner it started behind" in summary
    assert "The learners in the pairs (5) turn straight 2, left 2, right 1." in summary
    assert "| s02 | 2 of 2 |" in summary and "| s01 | 1 of 4 |" in summary
    assert F.report_lines(data)[0].startswith("# ") and F.report_lines(data)[1] == ""


def test_the_study_trains_the_default_and_tells_a_run_of_other_settings_apart(tmp_path):
    """Each seed trains the "default" variant's flags (`--preset default --cores 1`). A finished run
    is the default's when its config.json is what those flags give but for settings that leave the
    numbers (--out, --cores, ...); a run of the recipe is not, and a run from before a setting
    existed reads it as its default."""
    import dataclasses
    import train
    assert F.TRAIN_FLAGS == X.VARIANTS["default"][1] == ["--preset", "default", "--cores", "1"]
    config = lambda flags, **changed: {**dataclasses.asdict(train.parse_args([*flags, "--seed", "3", "--out", "x"])[0]),
                                       **changed}
    (tmp_path / "config.json").write_text(json.dumps(config(F.TRAIN_FLAGS, out="elsewhere", cores=2, progress=False)))
    assert F.trained_with(str(tmp_path), 3, F.TRAIN_FLAGS)
    assert not F.trained_with(str(tmp_path), 4, F.TRAIN_FLAGS)                            # another seed
    (tmp_path / "config.json").write_text(json.dumps(config(["--preset", "recipe"])))
    assert not F.trained_with(str(tmp_path), 3, F.TRAIN_FLAGS)
    earlier = {k: v for k, v in config(["--preset", "recipe"]).items() if k not in ("play_ahead", "cores")}
    (tmp_path / "config.json").write_text(json.dumps(earlier))
    assert F.trained_with(str(tmp_path), 3, ["--preset", "recipe"])


@pytest.mark.slow
def test_the_study_trains_each_seed_plays_each_configuration_once_and_writes_the_table(tmp_path, monkeypatch,
                                                                                       capsys):
    """A smoke run (train.PRESETS["smoke"], seed 3) on 3 of the 72: each configuration's outcome is
    what evaluate.evaluate counts on it alone, crashed vehicles come with collisions only, each
    with the vehicles it touched (each touched it back), the report has a row per configuration; --no-train reuses the run, and finds none elsewhere."""
    three = S.configurations()[:3]
    monkeypatch.setattr(F, "TRAIN_FLAGS", ["--preset", "smoke"])
    monkeypatch.setattr(F, "configurations", lambda: three)
    monkeypatch.chdir(tmp_path)
    assert F.main(["--seeds", "3", "--root", "runs"]) == 0
    data = json.loads((tmp_path / "results" / "failures.json").read_text())
    assert set(data) == {"command", "root", "configurations", "runs", "made_by"}
    assert data["command"] == "python -m research.failures --seeds 3 --root runs"
    assert data["configurations"] == [S.to_json(s) for s in three] and list(data["runs"]) == ["3"]
    run = data["runs"]["3"]
    assert run["run"] == "runs/seed3" and run["training"]["train_episodes"] == 12      # the smoke preset's 3 x 4
    cfg, policy = load_policy("runs/seed3")
    for s in three:
        alone = evaluate(make_env(cfg, [s]), policy, None, 0, each=True)
        record = run["outcomes"][s.name]
        assert (record["outcome"] == "collision", record["outcome"] == "timeout") == \
            (alone["collisions"] == 1, alone["timeouts"] == 1), s.name
        assert bool(record["crashed"]) == (record["outcome"] == "collision"), s.name
        assert all(s.vehicles[c["index"]].approach == c["approach"] and s.vehicles[c["index"]].turn == c["turn"]
                   for c in record["crashed"])
        touched = {(c["index"], j) for c in record["crashed"] for j in c["with"]}
        assert touched == {(j, i) for i, j in touched} and {i for i, _ in touched} == {c["index"] for c in
                                                                                        record["crashed"]}, s.name
    assert_same(X.brief(evaluate(make_env(cfg, three), policy, None, 0, each=True)), run["metrics"])   # ATT: NaN
    report = (tmp_path / "results" / "failures.md").read_text()
    rows = [line for line in report.split("## Every configuration")[1].splitlines() if line.startswith("| s")]
    assert sorted(row.split(" | ")[0][2:] for row in rows) == sorted(s.name for s in three)
    assert F.main(["--seeds", "3", "4", "--root", "runs", "--no-train"]) == 0      # seed 4 has no run: left out
    assert list(json.loads((tmp_path / "results" / "failures.json").read_text())["runs"]) == ["3"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        F.main(["--seeds", "3", "--root", "elsewhere", "--no-train"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip() == ("error: no finished runs under elsewhere for seeds 3 (run without "
                                                "--no-train)")
    monkeypatch.setattr(F, "TRAIN_FLAGS", ["--preset", "smoke", "--clip-range", "0.1"])   # runs/seed3 is not this
    for argv in (["--seeds", "3", "--root", "runs"], ["--seeds", "3", "--root", "runs", "--no-train"]):
        with pytest.raises(SystemExit) as stop:
            F.main(argv)
        assert stop.value.code == 2
        assert capsys.readouterr().err.strip() == ("error: runs/seed3 holds a run of other settings than `python train.py "
                                                    "--preset smoke --clip-range 0.1` (its config.json): move it away, or "
                                                    "give another --root")
