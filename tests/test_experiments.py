"""Tests for experiments.py: the statistics of the reports, the evaluation cache, the sweep backends."""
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
