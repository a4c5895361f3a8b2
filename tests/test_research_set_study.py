"""Tests for research/set_study.py: the set Master beside the paper's, its shuffled-order
evaluation, its tables and targets, and a study over two smoke runs."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import env as E
from research import set_study as SS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_shuffled_hands_the_policy_the_same_vehicles_in_a_new_order_each_decision():
    """s^M's slots (4 numbers each for the paper's Master) are permuted whole, anew at every
    decision, the Workers' inputs untouched, and the same seed gives the same orders."""
    seen = []
    policy = SS.shuffled(lambda obs, env: seen.append(obs) or [1], features=4, seed=0)
    master = np.arange(20, dtype=np.float32)
    for _ in range(6):
        policy({"master": master, "workers": np.ones((3, 4))}, None)
    slots = [obs["master"].reshape(5, 4) for obs in seen]
    assert all(sorted(map(tuple, s)) == sorted(map(tuple, master.reshape(5, 4))) for s in slots)
    assert len({s.tobytes() for s in slots}) > 1 and all((obs["workers"] == 1).all() for obs in seen)
    again = []
    policy = SS.shuffled(lambda obs, env: again.append(obs) or [1], features=4, seed=0)
    for _ in range(6):
        policy({"master": master, "workers": np.ones((3, 4))}, None)
    assert all(np.array_equal(a["master"], b["master"]) for a, b in zip(seen, again))


def made_up(sr):
    """A run's results with every condition's success rate `sr` (a dict per condition, else one)."""
    metrics = lambda v: {"success_rate": v, "collisions": round(100 * (1 - v)), "episodes": 100}
    return {**{name: metrics(sr.get(name, sr["k3"])) for name, *_ in SS.CONDITIONS},
            "z_spread": 0.1, "train": {"wall_seconds": 300.0, "cpu_seconds": 400.0}}


def test_the_targets_compare_either_master_under_the_same_training():
    """goal_lines: on the test split the set Master's mean minus the paper's (made-up 0.6 - 0.35 =
    +25 points: met), zero-shot 5 against 85% (0.7: not met), 6 to 8 vehicles against the set
    Master's own test split (0.55 - 0.6 = -5 points: within 10, met); a pair without runs has no
    rows."""
    runs = {"r/default-seed1": made_up({"k3": 0.9, "test": 0.3, "k5": 0.6}),
            "r/default-seed2": made_up({"k3": 0.9, "test": 0.4, "k5": 0.6}),
            "r/set-seed1": made_up({"k3": 0.8, "test": 0.6, "k5": 0.7, "crowded": 0.55})}
    lines = SS.goal_lines(runs)
    assert len(lines) == 2 + 3 and all("the 72" in line for line in lines[2:])
    assert lines[2].endswith("60.0% against 35.0%: +25.0 points | yes |")
    assert lines[3].endswith("70.0% (the paper's Master: 60.0%) | no |")
    assert lines[4].endswith("55.0% against 60.0%: -5.0 points | yes |")
    table = SS.summary_lines(runs)
    assert table[2].startswith(f"| {SS.VARIANTS['default']} | 1, 2 | 90% | 10 |") and len(table) == 4


def test_no_train_without_runs_is_one_error_line(tmp_path, capsys):
    """`python -m research.set_study --no-train --root EMPTY`: exit 2, one line, no traceback."""
    with pytest.raises(SystemExit) as stop:
        SS.main(["--no-train", "--root", str(tmp_path)])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.startswith("error: no finished runs") and len(err.splitlines()) == 1


@pytest.mark.slow
def test_a_study_over_two_smoke_runs_evaluates_every_condition(tmp_path, monkeypatch):
    """A smoke run of each Master, named as the study names them, evaluated under every condition:
    the 72 (100 episodes), the test split (200) and the crowded split (100, 6 to 8 vehicles, which
    the paper's Master plays reading 5 of them) once each, written to results/set_master.json
    with the tables in results/set_master.md; a second call reuses the cached evaluations."""
    for variant, flags in (("default", []), ("set", ["--master-arch", "set"])):
        out = tmp_path / "runs" / f"{variant}-seed1"
        run = subprocess.run([sys.executable, "-m", "research.train", "--preset", "smoke", "--seed", "1", "--out", str(out),
                              "--no-progress", *flags], capture_output=True, text=True, cwd=ROOT)
        assert run.returncode == 0, run.stderr
    monkeypatch.chdir(tmp_path)
    SS.study([1], 1, str(tmp_path / "runs"), train=False)
    data = json.loads((tmp_path / "results" / "set_master.json").read_text())
    assert len(data["runs"]) == 2 and "made_by" in data
    for r in data["runs"].values():
        assert {name for name, *_ in SS.CONDITIONS} | {"z_spread", "train"} == set(r) and r["z_spread"] >= 0
        assert r["k3"]["episodes"] == 100 and r["test"]["episodes"] == 200 and r["crowded"]["episodes"] == 100
        assert r["k5"]["learners"] == 5 and r["k4"]["learners"] == 4
    text = (tmp_path / "results" / "set_master.md").read_text()
    assert SS.VARIANTS["set"] in text and "| set-seed1 |" in text
    cached = os.path.getmtime(tmp_path / "runs" / "set-seed1" / "set_evaluation.json")
    SS.study([1], 1, str(tmp_path / "runs"), train=False)
    assert os.path.getmtime(tmp_path / "runs" / "set-seed1" / "set_evaluation.json") == cached
