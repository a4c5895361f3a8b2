"""Tests for research/scaling.py, the scaling study: the command trains the recipe and its no-Master
control on fresh configurations, evaluates every run and writes results/scaling.json, .md and .png,
end to end on a tiny budget in a scratch folder."""
import json

import pytest

import scenarios as S
from research import scaling as Z
from test_train import REPO, rows
from tools.generator import CLASSES


def small_fresh_set(tmp_path):
    """A fresh set of 4 from splits/fresh.json: the first configuration of each class, and the
    second simple one."""
    entries = json.loads((REPO / "splits" / "fresh.json").read_text())
    fresh = tmp_path / "fresh.json"
    fresh.write_text(json.dumps([next(e for e in entries if e["class"] == c) for c in CLASSES]
                                + [[e for e in entries if e["class"] == "simple"][1]]))
    return fresh


@pytest.mark.slow
def test_the_study_trains_evaluates_and_reports_every_run(tmp_path, monkeypatch, capsys):
    """8 Phase 2 episodes of the recipe on fresh configurations, seed 1, 2 evaluation episodes on
    the 72 and a 2-configuration split: the run folder is named by variant, training set and budget
    and its episodes are fresh ones; the JSON holds the run's evaluations and training figures, the
    report a row per configuration and per run, and the plot is written."""
    split = tmp_path / "split.json"
    split.write_text(json.dumps([S.to_json(s) for s in S.load_scenarios(str(REPO / "splits" / "test.json"))[:2]]))
    fresh = small_fresh_set(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert Z.main(["--episodes", "8", "--seeds", "1", "--variants", "maps", "--train", "fresh", "--eval-episodes", "2",
                   "--split", str(split), "--fresh-set", str(fresh), "--root", "runs", "--jobs", "1"]) == 0
    data = json.loads((tmp_path / "results" / "scaling.json").read_text())
    assert set(data) == {"command", "machine", "flags", "eval_episodes", "split", "fresh", "runs", "made_by"}
    assert data["split"]["configurations"] == 2 and data["eval_episodes"] == 2
    assert data["fresh"]["classes"] == {"coordination": 1, "simple": 2, "unsolvable": 1}
    planner = data["fresh"]["references"]["planner"]         # the privileged planner solves what a plan solves
    assert [planner[c]["success_rate"] for c in CLASSES] == [1, 1, 0]
    assert set(data["fresh"]["references"]) == {"rule", "planner"}
    assert list(data["runs"]) == ["runs/maps-fresh-8-seed1"]
    r = data["runs"]["runs/maps-fresh-8-seed1"]
    assert set(r) == {"variant", "train", "episodes", "seed", "k3", "k5", "random", "zero", "split", "fresh",
                      "training"}
    assert (r["variant"], r["train"], r["episodes"], r["seed"]) == ("maps", "fresh", 8, 1)
    assert r["k3"]["episodes"] == 2 and r["k5"]["learners"] == 5 and r["split"]["k3"]["episodes"] == 2
    assert {c: (m["episodes"], m["learners"]) for c, m in r["fresh"].items()} == \
        {"coordination": (1, 3), "simple": (2, 3), "unsolvable": (1, 3)}
    training = r["training"]
    assert set(training) == {"fit", "master_log_std", "wall_seconds", "cpu_seconds", "episodes_per_second",
                             "sim_seconds", "learn_seconds", "last100_success_rate", "train_episodes",
                             "train_collisions"}
    assert training["train_episodes"] == 8 and training["cpu_seconds"] > 0
    assert 0 < Z.playing_share(training) < 1      # the run's wall time: playing, then the PPO updates
    assert training["master_log_std"] == pytest.approx(-1.6, abs=0.05)       # the recipe's start, one update on
    assert all(e["scenario"].startswith("f") for e in rows(tmp_path / "runs" / "maps-fresh-8-seed1"))
    report = (tmp_path / "results" / "scaling.md").read_text()
    assert "| MAPS, the default recipe, fresh, 8 | 1 |" in report and "| maps-fresh-8-seed1 |" in report
    assert "| the privileged planner" in report and "1 need coordination, 2 are solved by a simple" in report
    assert (tmp_path / "results" / "scaling.png").stat().st_size > 0

    # On a machine without that run folder, --keep tabulates its record beside the runs there are
    # (none here), saying what made it; a record not asked for is not kept.
    made_by = data["made_by"]
    tabulate = ["--no-train", "--episodes", "8", "--variants", "maps", "no-master", "--train", "fresh",
                "--eval-episodes", "2", "--split", str(split), "--fresh-set", str(fresh), "--root", "elsewhere",
                "--keep", "results/scaling.json"]
    assert Z.main([*tabulate, "--seeds", "1", "2"]) == 0
    kept = json.loads((tmp_path / "results" / "scaling.json").read_text())
    assert kept["runs"] == {"runs/maps-fresh-8-seed1": {**r, "made_by": made_by}}
    report = (tmp_path / "results" / "scaling.md").read_text()
    assert "| maps-fresh-8-seed1 (kept) |" in report and "| MAPS, the default recipe, fresh, 8 | 1 |" in report
    assert f"1 run measured by `{made_by['command']}` on {made_by['date'][:10]} at commit " in report
    assert Z.main([*tabulate, "--seeds", "1", "--root", "./runs"]) == 0   # the run is here: its own record only
    again = json.loads((tmp_path / "results" / "scaling.json").read_text())["runs"]
    assert list(again) == ["./runs/maps-fresh-8-seed1"] and "made_by" not in again["./runs/maps-fresh-8-seed1"]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        Z.main([*tabulate, "--seeds", "2"])
    assert "no finished runs under elsewhere (run without --no-train), and none in" in capsys.readouterr().err
    other = tmp_path / "other.json"                # a file evaluated on another split is refused
    other.write_text(json.dumps(json.loads(split.read_text())[:1]))
    with pytest.raises(SystemExit):
        Z.main([*tabulate, "--seeds", "1", "--split", str(other)])
    assert "was evaluated on another split than" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        Z.main([*tabulate, "--seeds", "1", "--eval-episodes", "3"])
    assert "was evaluated on 2 episodes of the 72, not 3" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        Z.main([*tabulate, "--seeds", "1", "--flags=--no-obs-norm"])
    assert 'was trained with --flags "", not "--no-obs-norm"' in capsys.readouterr().err


def test_training_fit_and_the_masters_last_log_std_come_from_the_run_logs(tmp_path):
    """The training fit is the success rate of the last 10% of Phase 2 episodes (Phase 1's left
    out); the Master's log-std is its last update's, None when no update trained it (--no-master)."""
    (tmp_path / "episodes.csv").write_text("episode,phase,success\n" + "".join(
        f"{n},{'phase1' if n <= 5 else 'phase2'},{int(n > 26)}\n" for n in range(1, 36)))     # Phase 2: 6..35
    assert Z.training_fit(str(tmp_path)) == pytest.approx(1.0)          # the last 3 of 30
    (tmp_path / "episodes.csv").write_text("episode,phase,success\n" + "".join(f"{n},phase2,{n % 2}\n"
                                                                                for n in range(1, 21)))
    assert Z.training_fit(str(tmp_path)) == pytest.approx(0.5)          # episodes 19, 20
    (tmp_path / "updates.jsonl").write_text("".join(json.dumps({"update": n, "master/log_std": -1.6 - n / 10}) + "\n"
                                                    for n in range(1, 4)))
    assert Z.master_log_std(str(tmp_path)) == pytest.approx(-1.9)
    (tmp_path / "updates.jsonl").write_text(json.dumps({"update": 1, "worker/policy_loss": 0.1}) + "\n")
    assert Z.master_log_std(str(tmp_path)) is None


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "0"], "argument --episodes: must be >= 1, got 0"),
    (["--train", "train.json"], "argument --train: invalid choice: 'train.json'"),
    (["--flags=--no-such-flag"], "unrecognized arguments: --no-such-flag"),
    (["--split", "MISSING"], "--split: "),
    (["--fresh-set", str(REPO / "splits" / "test.json")], "--fresh-set: "),
    (["--no-train", "--root", "EMPTY"], "no finished runs under"),
    (["--keep", "MISSING"], "--keep tabulates earlier records beside the runs there are: give --no-train"),
    (["--no-train", "--keep", "MISSING"], "--keep: cannot read"),
    (["--no-train", "--keep", str(REPO / "splits" / "test.json")], "is not a results file of this study"),
])
def test_bad_arguments_are_one_error_line(argv, message, tmp_path, capsys):
    argv = [str(tmp_path / a.lower()) if a in ("MISSING", "EMPTY") else a for a in argv]
    with pytest.raises(SystemExit) as exit_:
        Z.main(argv)
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert exit_.value.code == 2 and len(errors) == 1 and message in errors[0], errors
    assert not (tmp_path / "results").exists()


def record(variant, train, episodes, seed, sr):
    """A results/scaling.json run record with success rate `sr` everywhere."""
    metrics = {"success_rate": sr, "collisions": 0, "episodes": 100, "learners": 3, "avg_travel_time": 5.0}
    return {"variant": variant, "train": train, "episodes": episodes, "seed": seed,
            **{k: dict(metrics) for k in ("k3", "k5", "random", "zero")}, "split": {"k3": metrics, "k5": metrics},
            "fresh": {c: dict(metrics) for c in CLASSES},
            "training": {"fit": sr, "master_log_std": None, "wall_seconds": 100.0, "cpu_seconds": 50.0,
                         "episodes_per_second": episodes / 100.0, "sim_seconds": 60.0, "learn_seconds": 40.0,
                         "last100_success_rate": sr, "train_episodes": episodes, "train_collisions": 0}}


def test_the_tables_group_runs_by_configuration_in_the_studys_order_and_estimate_the_missing_budgets():
    """scaling_lines: a row per (variant, training set, budget) over its seeds, MAPS before no
    Master, the 72 before fresh; the budgets of BUDGETS with no run are estimated from the runs'
    rates (10,000 episodes in 100 s and 50 CPU s: 10^5 takes 0.3 h of wall time, 0.1 h of CPU).
    sweep_lines: a row per batch in SWEEP's order (the previous recipe first)."""
    runs = {f"r/{v}-{t}-10000-seed{s}": record(v, t, 10000, s, sr)
            for v, t in (("no-master", "72"), ("maps", "fresh"), ("maps", "72")) for s, sr in ((43, 0.5), (42, 0.3))}
    sweep = {f"r/{v}-72-10000-seed42": record(v, "72", 10000, 42, 0.4) for v in ("recipe-512", "maps", "recipe-32")}
    data = {"command": "c", "machine": "m", "flags": [], "runs": runs, "sweep": {"runs": sweep}}
    lines = Z.scaling_lines(data)
    rows = [line.split(" | ")[:3] for line in lines if line.startswith("| ") and "seeds" not in line]
    assert rows == [["| MAPS, the default recipe, 72, 10,000", "42, 43", "40 ± 127%"],
                    ["| MAPS, the default recipe, fresh, 10,000", "42, 43", "40 ± 127%"],
                    ["| no Master, 72, 10,000", "42, 43", "40 ± 127%"]]
    assert ("Not run: 100,000, 1,000,000 episodes. At the mean rate of the runs above (100.0 episodes per wall "
            "second, 200.0 per CPU second, one process each) one run of 100,000 episodes would take about 0.3 h of "
            "wall time (0.1 h of CPU)") in lines[-1] and "(60% of it playing episodes, the rest the PPO updates" in lines[-1]
    sweep_rows = [line.split(" | ")[0] for line in Z.sweep_lines(data)[2:] if line.startswith("| ")][1:]
    assert sweep_rows == [f"| {name}: {Z.SWEEP[name][0]}" for name in ("recipe-32", "maps", "recipe-512")]
    assert Z.sweep_lines({"runs": runs}) == ["(No sweep in these results: `python -m research.scaling --sweep`.)"]


def test_the_cost_table_gives_each_cells_rate_its_playing_share_and_a_million_episodes_at_that_rate():
    """cost_lines (docs/speed.md): 10,000 episodes in 50 CPU s is 200 episodes per CPU second, so
    10^6 take 5,000 CPU s (1.4 h); 60 of its 100 wall seconds played, so the PPO updates' 40% of
    that is 0.556 h. A record without the split (an older summary.json) shows a dash."""
    runs = {"r/maps-72-10000-seed42": record("maps", "72", 10000, 42, 0.5)}
    lines = Z.cost_lines({"runs": runs})
    assert lines[2] == "| MAPS, the default recipe, 72, 10,000 | 42 | 200 | 60% | 1.4 | 0.556 |"
    del runs["r/maps-72-10000-seed42"]["training"]["sim_seconds"]
    assert Z.cost_lines({"runs": runs})[2].endswith("| 200 | – | 1.4 | – |")


def test_the_fresh_table_pools_the_classes_by_their_sizes_and_adds_the_references():
    """fresh_lines: a class's SR and the SR over all: 1 of 10 that need coordination, 60 of 80
    simple ones, none of 10 unsolvable is 61 of 100; collisions / 100 over all; a row per
    (variant, training set, budget) over its seeds, then each reference."""
    def by_class(successes, collisions=0):
        return {c: {"success_rate": n / size, "episodes": size, "collisions": collisions, "learners": 3}
                for c, n, size in zip(CLASSES, successes, (10, 80, 10))}
    run = record("maps", "fresh", 10000, 42, 0.5)
    run["fresh"] = by_class((1, 60, 0), collisions=5)
    assert Z.pooled(run["fresh"]) == pytest.approx(0.61) and Z.pooled(run["fresh"], ["simple"]) == 0.75
    data = {"runs": {"r/maps-fresh-10000-seed42": run},
            "fresh": {"path": "splits/fresh.json", "configurations": 100,
                      "classes": {"coordination": 10, "simple": 80, "unsolvable": 10},
                      "references": {"planner": by_class((10, 80, 0))}}}
    lines = Z.fresh_lines(data)
    assert "10 need coordination, 80 are solved by a simple behaviour" in lines[0]
    assert lines[2].startswith("| variant, training set, episodes | seeds | SR, all 100 | SR, needs coordination (10) |")
    assert lines[4] == "| MAPS, the default recipe, fresh, 10,000 | 42 | 61% | 10% | 75% | 0% | 15 |"
    assert lines[5].startswith("| the privileged planner") and lines[5].endswith("| – | 90% | 100% | 100% | 0% | 0 |")
    assert Z.fresh_lines({"runs": {}}) == ["(No fresh set in these results: they predate it.)"]


@pytest.mark.slow
def test_the_plot_draws_every_variant_on_both_training_sets(tmp_path):
    """plot: a run of each variant on each training set at two budgets gives one PNG (each
    variant has a line style and a marker of its own)."""
    runs = {f"r/{v}-{t}-{e}-seed42": record(v, t, e, 42, 0.5) for v in Z.VARIANTS for t in Z.TRAIN_SETS
            for e in (10000, 100000)}
    assert len(Z.STYLES) == len(Z.VARIANTS) and len(set(Z.STYLES)) == len(Z.STYLES)
    Z.plot({"runs": runs}, str(tmp_path / "scaling.png"))
    assert (tmp_path / "scaling.png").read_bytes()[:4] == b"\x89PNG"
