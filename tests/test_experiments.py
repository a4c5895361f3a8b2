"""Tests for experiments.py: the statistics of the reports, the evaluation cache, Table 2's
training-collision count CC, and the sweep backends."""
import csv
import functools
import json
import os
import shutil
import sys

import pytest

import analyses as A
import experiments as X
import train


def test_mean_ci_is_the_t_interval_over_seeds():
    """1, 2, 3: mean 2, sample std 1, t_{0.975, 2} = 4.30, half-width 4.30 / sqrt(3) = 2.48."""
    assert X.mean_ci([1.0, 2.0, 3.0]) == "2 ± 2.5"
    assert X.mean_ci([0.5, float("nan"), 0.5]) == "0.5 ± 0"      # NaN (no crossing) is left out
    assert X.mean_ci([7.0]) == "7" and X.mean_ci([]) == "n/a"
    assert X.fmt(10000.0) == "10,000" and X.fmt(0.8841) == "0.884"


def test_evaluate_run_keeps_its_evaluations_and_reuses_them(tmp_path, monkeypatch):
    out = tmp_path / "run"
    train.train(train.Config(**train.PRESETS["smoke"], out=str(out)))
    first = X.evaluate_run(str(out), episodes=3)
    assert set(first) == {"k3", "k5", "random", "zero", "train"} and first["k3"]["episodes"] == 3
    assert json.loads((out / "evaluation.json").read_text())["key"] == {"episodes": 3, "seed": 0}

    def fail(*args):
        raise AssertionError("evaluated again")
    monkeypatch.setattr(X, "evaluate", fail)
    assert json.dumps(X.evaluate_run(str(out), episodes=3)) == json.dumps(first)   # reused (NaN-safe)
    with pytest.raises(AssertionError, match="evaluated again"):
        X.evaluate_run(str(out), episodes=4)                       # other episodes: evaluated anew


# --- Table 2's CC: collisions in the first 900 training episodes after Phase 1 ---------------------------
EPISODES_CSV = ["episode", "phase", "cycle", "scenario", "success", "collision", "reward", "master_reward",
                "travel_time", "steps"]


def hand_made_run(folder, rows, episodes=100):
    """A run folder with a hand-made episodes.csv of (phase, success, collision) rows, a
    summary.json, and an evaluation.json newer than checkpoint.pt made with `episodes` (Table 2's
    100), so evaluate_run reuses it and reads only the training log (no network is ever built)."""
    folder.mkdir()
    (folder / "checkpoint.pt").write_bytes(b"not read")
    (folder / "summary.json").write_text(json.dumps({"train_episodes": len(rows)}))
    with open(folder / "episodes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, EPISODES_CSV)
        writer.writeheader()
        for n, (phase, success, collision) in enumerate(rows, 1):
            writer.writerow({"episode": n, "phase": phase, "cycle": -1 if phase == "phase1" else 0, "scenario": "s01-r0",
                             "success": success, "collision": collision, "reward": 0.0, "master_reward": 0.0,
                             "travel_time": 5.0, "steps": 5})
    (folder / "evaluation.json").write_text(json.dumps({"key": {"episodes": episodes, "seed": 0}, "results": {}}))
    stamp = os.path.getmtime(folder / "checkpoint.pt")
    os.utime(folder / "evaluation.json", (stamp + 1, stamp + 1))
    return str(folder)


def test_table2_cc_counts_the_first_900_episodes_after_phase_1(tmp_path):
    """experiments.evaluate_run's train.first900_collisions is Table 2's CC (§5.1: the paper's
    900-episode budget): Phase 1's 60 episodes, all collisions here, do not count, nor do Phase
    2's collisions after its 900th episode. Phase 2: a collision on every 10th of episodes 1-600
    (60), on 900 (counted) and 901 (not); successes on 601-1000 otherwise: CC = 61 (with Phase 1
    counted it would be 120; with no 900 cap, 62). Its moving-500 SR reaches 0.5 at Phase 2
    episode 850, where 250 of the last 500 succeeded (Phase 1 counted: 910)."""
    phase1 = [("phase1", 0, 1)] * 60
    phase2 = [("phase2", 0, int(n % 10 == 0)) if n <= 600 else
              ("phase2", 0, 1) if n in (900, 901) else ("phase2", 1, 0) for n in range(1, 1001)]
    logged = X.evaluate_run(hand_made_run(tmp_path / "paper", phase1 + phase2))["train"]
    assert logged["first900_collisions"] == 61
    assert logged["episodes_to_sr50"] == 850


def test_table2_cc_of_an_imitate_run_counts_its_imitation_episodes(tmp_path):
    """`--imitate` has no Phase 1 and logs its episodes as phase "imitate": they are its training
    episodes, so CC counts them (Table 2's note). A run shorter than 900 episodes (a baseline's
    "phase2" log, or the 600 of --imitate) counts all of its collisions."""
    imitate = [("imitate", 0, int(n in (3, 77, 599))) for n in range(1, 601)]
    assert X.evaluate_run(hand_made_run(tmp_path / "imitate", imitate))["train"]["first900_collisions"] == 3
    short = [("phase2", 0, int(n % 4 == 0)) for n in range(1, 301)]
    assert X.evaluate_run(hand_made_run(tmp_path / "short", short))["train"]["first900_collisions"] == 75


def test_an_imitate_run_logs_phase_imitate_and_its_cc_is_its_training_collisions(tmp_path):
    """The label the hand-made log above relies on, from a real (3-episode) --imitate run."""
    out = tmp_path / "imitate"
    summary = train.train(train.Config(**{**train.PRESETS["smoke"], "imitate": True,
                                                        "imitate_episodes": 3}, out=str(out)))
    with open(out / "episodes.csv") as f:
        assert {r["phase"] for r in csv.DictReader(f)} == {"imitate"}
    results = X.evaluate_run(str(out), episodes=1)
    assert results["train"]["first900_collisions"] == summary["train_collisions"]
    assert results["train"]["phase1_episodes"] == 0 and results["train"]["train_episodes"] == 3


# --- the sweep backends: the local process pool, and Ray (--ray; optional) -----------------------
def test_a_sweep_on_a_local_ray_instance_gives_the_local_pools_results_in_order(tmp_path, monkeypatch):
    """`--ray` with no address: ray.init() starts a local instance; train_run and evaluate_run run as
    Ray tasks in the driver's working directory, so relative run folders (--root) resolve there."""
    pytest.importorskip("ray")
    train.train(train.Config(**train.PRESETS["smoke"], out=str(tmp_path / "recipe-seed1")))
    shutil.copytree(tmp_path / "recipe-seed1", tmp_path / "recipe-seed2")       # a second finished run
    runs = [("recipe", 1, "recipe-seed1"), ("recipe", 2, "recipe-seed2")]     # finished: train_run skips them
    evaluate = functools.partial(X.evaluate_run, episodes=3)
    with X.job_pool(1, "") as map_jobs:             # ray.init() from the repository, as `python experiments.py`
        monkeypatch.chdir(tmp_path)                 # the driver moves; the Ray workers started in the repository
        assert map_jobs(os.path.abspath, ["a", "b"]) == [str(tmp_path / "a"), str(tmp_path / "b")]
        outs = map_jobs(X.train_run, runs)
        on_ray = map_jobs(evaluate, outs)
    assert outs == ["recipe-seed1", "recipe-seed2"]
    assert all((tmp_path / o / "evaluation.json").is_file() for o in outs)   # written into the driver's root
    for o in outs:
        (tmp_path / o / "evaluation.json").unlink()
    with X.job_pool(2) as map_jobs:
        local = map_jobs(evaluate, outs)
    assert json.dumps(on_ray) == json.dumps(local)


@pytest.mark.parametrize("argv", [["experiments", "table2"], ["experiments", "investigate", "--no-train"],
                                  ["analyses", "--results", "results"]])
def test_ray_without_the_ray_package_is_one_error_line_and_starts_nothing(argv, tmp_path, monkeypatch, capsys):
    """ray is optional (not in requirements.txt): `--ray` without it exits 2 before any run starts."""
    monkeypatch.setitem(sys.modules, "ray", None)               # `import ray` raises ImportError
    monkeypatch.chdir(tmp_path)
    main = {"experiments": X.main, "analyses": A.main}[argv[0]]
    with pytest.raises(SystemExit) as exit_:
        main(argv[1:] + ["--root", "runs", "--ray"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.splitlines() == ["error: --ray needs the ray package (pip install ray)"]
    assert list(tmp_path.iterdir()) == []


def test_ray_with_a_bad_address_is_one_error_line(tmp_path, capsys):
    pytest.importorskip("ray")
    with pytest.raises(SystemExit) as exit_:
        X.main(["table2", "--ray", "no-such-address", "--root", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "Traceback" not in err, err
    assert [line for line in err.splitlines() if "error" in line] == [
        "error: --ray no-such-address: Invalid address format: no-such-address"], err
    assert list(tmp_path.iterdir()) == []


# --- issue 11's levers (`python experiments.py levers`, docs/levers.md) ----------------------------
def test_each_lever_variant_is_the_levers_baseline_plus_its_flags_and_lever_d_starts_from_the_planner(
        tmp_path, monkeypatch):
    """Every lever run trains the recipe on the train split (G); a lever differs from lever-base by
    its own flags, its control by --no-master. lever-d's run is started from the planner
    imitation of the same seed, trained first (train_run's commands, recorded, nothing trained)."""
    assert X.LEVERS[:2] == ["lever-base", "lever-base-no-master"] and len(X.LEVERS) == 13
    for variant in X.LEVERS:
        flags = X.VARIANTS[variant][1]
        assert flags[:2] == X.G and ("--no-master" in flags) == variant.endswith("-no-master"), variant
    assert X.VARIANTS["lever-a"][1] == [*X.G, "--differentiable-proto"]
    assert X.VARIANTS["lever-c-no-master"][1] == [*X.G, "--prioritized-scenarios", "--no-master"]
    assert "lever-a-no-master" not in X.VARIANTS       # it trains the Master: no control of its own
    commands = []
    monkeypatch.setattr(X.subprocess, "run", lambda cmd, **kwargs: commands.append(cmd))
    X.train_run(("lever-d", 7, str(tmp_path / "lever-d-seed7")))
    start = str(tmp_path / "lever-imitate-planner-seed7")
    assert [c[c.index("--out") + 1] for c in commands] == [start, str(tmp_path / "lever-d-seed7")]
    assert commands[0][-7:] == ["--preset", "paper", "--imitate", "--teacher", "planner", *X.G]
    assert commands[1][-2:] == ["--init-from", start]


def test_every_lever_variants_flags_are_a_valid_train_config(tmp_path):
    """train.py accepts each lever run's flags (needs issue 10's --scenarios and --teacher)."""
    fields = {f.name for f in train.dataclasses.fields(train.Config)}
    if not {"scenarios", "teacher"} <= fields:
        pytest.skip("issue 10's --scenarios and --teacher are not merged into train.py yet")
    for variant in [*X.LEVERS, "lever-imitate-planner", "lever-imitate-planner-no-master"]:
        train.parse_args([*X.VARIANTS[variant][1], "--out", str(tmp_path / variant)])


def test_the_levers_command_sweeps_the_lever_variants_into_runs_levers_with_200_evaluation_episodes(monkeypatch):
    """`python experiments.py levers` is investigate over LEVERS, with its own root and report
    (results/levers.md, not investigation.md) and issue 11's 200 evaluation episodes."""
    calls = []
    monkeypatch.setattr(X, "run_variants", lambda *args: calls.append(args) or {})
    for name in ("plot_learning_curves", "summary_table", "variant_tables"):
        monkeypatch.setattr(X, name, lambda *args: [])
    monkeypatch.setattr(X, "write_report", lambda name, lines, data: calls.append((name, lines[0])))
    assert X.main(["levers", "--no-train"]) == 0
    assert calls[0] == (X.LEVERS, [42, 1, 2], 2, "runs/levers", False, None, 200)
    assert calls[1] == ("levers", "# The levers of issue 11: the tables")
