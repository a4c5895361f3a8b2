"""Tests for research/ceiling.py, the ceiling at scale: the command trains the DAgger copy of the
margin planner on fresh configurations and RL from it, evaluates both and writes
results/ceiling.json and .md, end to end on a tiny budget in a scratch folder."""
import json

import pytest

import scenarios as S
from research import ceiling as C
from research import experiments as X
from test_research_scaling import small_fresh_set
from test_train import REPO, rows


def fake_reference(item):
    """evaluate_reference's metrics shape, without playing the planners' episodes (slow on highway-env)."""
    name, where, k = item
    return {"success_rate": 0.5, "collisions": 1, "episodes": 2, "learners": k, "avg_travel_time": 5.0}


@pytest.mark.slow
def test_the_ceiling_trains_the_copy_then_rl_from_it_and_reports_both(tmp_path, monkeypatch):
    """4 DAgger episodes (rounds of 2, half the learned round's states labelled) on fresh
    configurations, then 4 RL episodes from the copy: each run folder is named by run and seed,
    the RL run starts from its seed's copy, the JSON holds both runs' evaluations, the copy's label
    accuracy and the references; the report a row per run."""
    split = tmp_path / "split.json"
    split.write_text(json.dumps([S.to_json(s) for s in S.load_scenarios(str(REPO / "splits" / "test.json"))[:2]]))
    monkeypatch.setattr(C, "DAGGER", ["--preset", "smoke", "--imitate", "--teacher", "planner-margin", "--scenarios",
                                      "fresh", "--imitate-episodes", "4", "--imitate-round", "2", "--lockstep", "2",
                                      "--imitate-replay", "50", "--imitate-label-share", "0.5"])
    monkeypatch.setattr(C, "RL_EPISODES", 4)
    monkeypatch.setattr(X, "evaluate_reference", fake_reference)
    monkeypatch.chdir(tmp_path)
    fresh = small_fresh_set(tmp_path)
    assert C.main(["--runs", "dagger", "dagger-rl", "--seeds", "3", "--eval-episodes", "2", "--split", str(split),
                   "--fresh-set", str(fresh), "--root", "runs"]) == 0
    data = json.loads((tmp_path / "results" / "ceiling.json").read_text())
    assert list(data["runs"]) == ["runs/dagger-seed3", "runs/dagger-rl-seed3"]
    copy, rl = data["runs"]["runs/dagger-seed3"], data["runs"]["runs/dagger-rl-seed3"]
    assert (copy["run"], copy["seed"], rl["run"]) == ("dagger", 3, "dagger-rl")
    assert 0 <= copy["label_accuracy"] <= 1 and rl["label_accuracy"] is None
    assert copy["training"]["train_episodes"] == rl["training"]["train_episodes"] == 4
    assert copy["k3"]["episodes"] == 2 and copy["split"]["k5"]["learners"] == 5 and "zero" in rl
    assert all(e["phase"] == "imitate" and e["scenario"].startswith("f") for e in rows(tmp_path / "runs" / "dagger-seed3"))
    config = json.loads((tmp_path / "runs" / "dagger-rl-seed3" / "config.json").read_text())
    assert config["init_from"] == "runs/dagger-seed3" and config["scenarios"] == "fresh"
    assert set(data["references"]) == set(C.REFERENCES) and data["references"]["planner"]["split"]["k5"]["learners"] == 5
    assert {c: m["episodes"] for c, m in copy["fresh"].items()} == {"coordination": 1, "simple": 2, "unsolvable": 1}
    margin = data["references"]["planner-margin"]["fresh"]     # the teacher, on the fresh set too
    assert margin["unsolvable"]["success_rate"] == 0 and data["fresh"] == str(fresh)
    report = (tmp_path / "results" / "ceiling.md").read_text()
    assert f"| dagger: {C.RUNS['dagger'][0]} | 3 |" in report and f"| {X.REFERENCES['planner-margin'][0]} | – |" in report


def test_rl_from_the_copy_without_its_copy_is_one_error_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        C.main(["--runs", "dagger-rl", "--root", str(tmp_path / "runs")])
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert exit_.value.code == 2 and len(errors) == 1 and "starts from the dagger run of its seed" in errors[0]
