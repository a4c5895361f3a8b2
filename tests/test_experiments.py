"""Tests for research/experiments.py: the statistics of the reports, the evaluation cache, Table 2's
training-collision count CC, the sweep backends, and a sweep run from another folder, whose
failed run or Ctrl-C is one line."""
import contextlib
import csv
import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import like_a_terminal
import env as E
import scenarios as S
import train
from research import analyses as A
from research import experiments as X
from research import train as research_train


def test_mean_ci_is_the_t_interval_over_seeds():
    """1, 2, 3: mean 2, sample std 1, t_{0.975, 2} = 4.30, half-width 4.30 / sqrt(3) = 2.48."""
    assert X.mean_ci([1.0, 2.0, 3.0]) == "2 ± 2.5"
    assert X.mean_ci([0.5, float("nan"), 0.5]) == "0.5 ± 0"      # NaN (no crossing) is left out
    assert X.mean_ci([7.0]) == "7" and X.mean_ci([]) == "n/a"
    assert X.fmt(10000.0) == "10,000" and X.fmt(0.8841) == "0.884"


@pytest.mark.slow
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


@pytest.mark.slow
def test_an_imitate_run_logs_phase_imitate_and_its_cc_is_its_training_collisions(tmp_path):
    """The label the hand-made log above relies on, from a real (3-episode) --imitate run."""
    out = tmp_path / "imitate"
    summary = research_train.train(research_train.Config(**{**train.PRESETS["smoke"], "imitate": True,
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
    with X.job_pool(1, "") as map_jobs:             # ray.init() from the repository, as `python -m research.experiments`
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


# --- a sweep from another folder; a failed run and Ctrl-C are one line ------------------------------
REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_a_sweep_trains_from_any_folder_and_a_failed_run_is_one_line(tmp_path, monkeypatch):
    """Train_run starts the repository's train.py (and baselines/) wherever the
    sweep runs from; the run folders go under the working directory. A run that fails is one
    error line naming it and the run's own last line (not a CalledProcessError traceback)."""
    monkeypatch.setitem(X.VARIANTS, "smoke", ("the smoke preset", ["--preset", "smoke", "--cycles", "1"]))
    monkeypatch.setitem(X.VARIANTS, "bad", ("a bad flag", ["--preset", "smoke", "--clip-range", "nan"]))
    monkeypatch.chdir(tmp_path)
    assert X.train_run(("smoke", 1, "runs/smoke-seed1")) == "runs/smoke-seed1"
    assert (tmp_path / "runs" / "smoke-seed1" / "summary.json").is_file()
    with pytest.raises(SystemExit) as error:
        X.train_run(("bad", 1, "runs/bad-seed1"))
    assert error.value.code == ("error: the run runs/bad-seed1 failed (exit status 2): "
                                "error: --clip-range must be a finite number, got nan")


@pytest.mark.slow
def test_an_interrupted_run_of_a_sweep_continues_from_its_checkpoint_and_one_of_other_flags_starts_over(
        tmp_path, monkeypatch):
    """A study's long runs can span sessions: train_run continues a run folder that holds a
    checkpoint but no summary (an interrupted run) with --resume when the checkpoint's config is
    the one the run's flags give, and starts it over (--force) when the flags are others."""
    smoke = ["--preset", "smoke", "--cycles", "1"]
    monkeypatch.setitem(X.VARIANTS, "smoke", ("the smoke preset", smoke))
    monkeypatch.chdir(tmp_path)
    X.train_run(("smoke", 1, "runs/smoke-seed1"))
    finished = json.loads((tmp_path / "runs/smoke-seed1/summary.json").read_text())
    (tmp_path / "runs/smoke-seed1/summary.json").unlink()          # as if stopped after its last checkpoint
    commands, run = [], subprocess.run
    monkeypatch.setattr(X.subprocess, "run", lambda cmd, **kw: commands.append(cmd) or run(cmd, **kw))
    X.train_run(("smoke", 1, "runs/smoke-seed1"))
    assert commands[-1][-2:] == ["--resume", "runs/smoke-seed1"] and "--force" not in commands[-1]
    resumed = json.loads((tmp_path / "runs/smoke-seed1/summary.json").read_text())
    assert resumed["train_episodes"] == finished["train_episodes"]
    (tmp_path / "runs/smoke-seed1/summary.json").unlink()
    run = lambda cmd, **kw: subprocess.CompletedProcess(cmd, 0, "", "")     # the command alone, not its run
    X.train_run(("smoke", 1, "runs/smoke-seed1", [*smoke, "--clip-range", "0.1"]))      # other flags
    assert "--resume" not in commands[-1] and commands[-1][-7:] == ["--force", *smoke, "--clip-range", "0.1"]


def processes_naming(text):
    """The pids of the processes whose command line holds `text`."""
    pids = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            if text in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace"):
                pids.append(pid)
        except OSError:
            pass
    return pids


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["local", "ray"])
def test_ctrl_c_ends_a_sweep_with_one_line_and_exit_130(backend, tmp_path):
    """Ctrl-C (SIGINT to the terminal's process group) while the sweep's first runs train: exit
    status 130 and one line, no traceback from the driver, its workers or their train.py; the
    interrupted runs have no summary.json and no process of the sweep is left."""
    if backend == "ray":
        pytest.importorskip("ray")
    root = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "research.experiments", "investigate", "--variants", "paper",
                             "--seeds", "1", "2", "3", "--root", str(root), *(["--ray"] if backend == "ray" else [])],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "PYTHONPATH": str(REPO)},
                            preexec_fn=like_a_terminal)
    started = time.time()
    while not (root / "paper-seed1" / "checkpoint.pt").exists() and time.time() - started < 120:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    lines = [line for line in err.splitlines() if line and "INFO" not in line.split()]     # Ray logs its start
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert lines == ["interrupted: the finished runs are kept; the same command trains the rest"], err
    assert not (root / "paper-seed1" / "summary.json").exists() and not (tmp_path / "results").exists()
    while processes_naming(str(root)) and time.time() - started < 180:
        time.sleep(0.5)
    assert processes_naming(str(root)) == []


# --- how far each method generalizes --------------------------------------------------
def two_configurations(path, first=0):
    """A scenario file of two configurations of splits/test.json (from index `first`)."""
    split = json.loads((REPO / "splits" / "test.json").read_text())
    path.write_text(json.dumps(split[first:first + 2]))
    return str(path)


@pytest.mark.slow
def test_evaluate_run_adds_the_split_to_its_cache_and_evaluates_only_what_is_missing(tmp_path, monkeypatch):
    """evaluate_run(split=FILE) keeps the 72's cached evaluations and adds each configuration of
    FILE once, with 3 and 5 learners; asked again it reuses them; a split of other content (its
    SHA-256) is evaluated anew, the 72's still reused."""
    out = tmp_path / "run"
    train.train(train.Config(**train.PRESETS["smoke"], out=str(out)))
    on_72 = X.evaluate_run(str(out), episodes=3)
    calls, evaluate = [], X.evaluate

    def spy(env, policy, episodes, seed, each=False):
        calls.append((len(env.scenarios), env.n_learners, each))
        return evaluate(env, policy, episodes, seed, each)
    monkeypatch.setattr(X, "evaluate", spy)
    split = two_configurations(tmp_path / "split.json")
    first = X.evaluate_run(str(out), episodes=3, split=split)
    assert calls == [(2, 3, True), (2, 5, True)]                  # only the split, each once, k = 3 and 5
    assert json.dumps({k: first[k] for k in ("k3", "k5", "random", "zero")}) == json.dumps(
        {k: on_72[k] for k in ("k3", "k5", "random", "zero")})                  # NaN-safe
    assert first["split"]["k3"]["episodes"] == first["split"]["k5"]["episodes"] == 2
    assert first["split"]["k5"]["learners"] == 5
    calls.clear()
    assert json.dumps(X.evaluate_run(str(out), episodes=3, split=split)) == json.dumps(first) and calls == []
    assert "split" not in X.evaluate_run(str(out), episodes=3)          # table2's results stay as they were
    X.evaluate_run(str(out), episodes=3, split=two_configurations(tmp_path / "split.json", first=2))
    assert calls == [(2, 3, True), (2, 5, True)]


def metrics(sr, collisions, att, episodes):
    return {"episodes": episodes, "learners": 3, "success_rate": sr, "collision_rate": 1 - sr, "collisions": collisions,
            "timeouts": round(episodes * (1 - sr)) - collisions, "mean_reward": 0.0, "episode_rewards": [0.0],
            "avg_travel_time": att}


def generalization_run(folder, split, k3, k5, split_k3, split_k5):
    """A finished run folder whose evaluation.json already holds every condition of the table
    (the 72's, and the split's under its SHA-256), so nothing is evaluated."""
    hand_made_run(folder, [("phase2", 1, 0)])
    cache = json.loads((folder / "evaluation.json").read_text())
    cache["results"] = {"k3": k3, "k5": k5}
    cache["split"] = {"key": {"sha256": X.file_digest(split)}, "results": {"k3": split_k3, "k5": split_k5}}
    (folder / "evaluation.json").write_text(json.dumps(cache))
    stamp = os.path.getmtime(folder / "checkpoint.pt")
    os.utime(folder / "evaluation.json", (stamp + 1, stamp + 1))


def test_the_generalization_table_is_the_mean_and_t_interval_over_the_finished_seeds(tmp_path, monkeypatch):
    """Two seeds of the recipe: SR on the 72 0.9 and 0.8, unseen 0.2 and 0.1 (of 200: 150 and 170
    collisions), zero-shot 0.5 and 0.7 / 0.3 and 0.1. Means 85%, 15%; t interval 12.71 * 7.07 /
    sqrt(2) = 63.6 points (zero-shot: 127); the gap, -70 points in both seeds, has no interval. Collisions / 100
    unseen: 75 and 85, mean 80. Seed 3 is not asked for and seed 2 has no summary.json (unfinished):
    both left out. One ceiling seed, the two references once; the run folders are never evaluated."""
    monkeypatch.chdir(tmp_path)
    split = two_configurations(tmp_path / "split.json")
    root, ceiling = tmp_path / "table2", tmp_path / "ceiling"
    root.mkdir(), ceiling.mkdir()
    generalization_run(root / "recipe-seed42", split, metrics(0.9, 10, 6.0, 100), metrics(0.5, 40, 6.5, 100),
                       metrics(0.2, 150, 5.0, 200), metrics(0.3, 130, 5.5, 200))
    generalization_run(root / "recipe-seed1", split, metrics(0.8, 20, 7.0, 100), metrics(0.7, 30, 6.0, 100),
                       metrics(0.1, 170, 4.0, 200), metrics(0.1, 160, 4.5, 200))
    generalization_run(root / "recipe-seed3", split, *[metrics(0.0, 100, 9.0, 100)] * 4)
    (root / "paper-seed2").mkdir()                                  # unfinished: no summary.json
    generalization_run(ceiling / "imitate-planner-seed42", split, metrics(0.6, 40, 4.0, 100),
                       metrics(0.4, 60, 4.0, 100), metrics(0.3, 140, 3.5, 200), metrics(0.2, 160, 3.5, 200))
    references = {("planner", "72", 3): metrics(1.0, 0, 4.5, 100), ("planner", "72", 5): metrics(1.0, 0, 4.6, 100),
                  ("planner", split, 3): metrics(1.0, 0, 4.39, 200), ("planner", split, 5): metrics(0.99, 2, 4.4, 200),
                  ("rule", "72", 3): metrics(1.0, 0, 7.15, 100), ("rule", "72", 5): metrics(1.0, 0, 7.2, 100),
                  ("rule", split, 3): metrics(0.685, 63, 7.0, 200), ("rule", split, 5): metrics(0.6, 80, 7.1, 200),
                  **{("planner-margin", where, k): metrics(0.9, 10, 5.0, 100) for where in ("72", split) for k in (3, 5)}}

    @contextlib.contextmanager
    def serial(jobs):
        yield lambda fn, items: [fn(item) for item in items]
    monkeypatch.setattr(X, "job_pool", serial)
    monkeypatch.setattr(X, "evaluate_reference", references.__getitem__)
    monkeypatch.setattr(X, "evaluate", lambda *args, **kwargs: pytest.fail("a run folder was evaluated"))
    X.generalization(str(root), str(ceiling), [42, 1, 2], split=split)
    data = json.loads((tmp_path / "results" / "generalization.json").read_text())
    assert sorted(data["runs"]) == sorted([str(root / "recipe-seed42"), str(root / "recipe-seed1"),
                                           str(ceiling / "imitate-planner-seed42")])
    assert "episode_rewards" not in data["runs"][str(root / "recipe-seed1")]["split"]["k3"]
    assert data["references"]["rule"]["split"]["k3"]["success_rate"] == 0.685
    rows = {line.split(" | ")[0]: line.split(" | ")[1:] for line in
            (tmp_path / "results" / "generalization.md").read_text().splitlines() if line.startswith("| ")}
    assert rows["| " + X.GENERALIZATION_NAMES["recipe"]] == [
        "42, 1", "85 ± 64%", "15 ± 64", "6.5 ± 6.4", "15 ± 64%", "80 ± 64", "4.5 ± 6.4", "-70%", "60 ± 127%", "20 ± 127% |"]
    assert rows["| " + X.GENERALIZATION_NAMES["imitate-planner"]][:4] == ["42", "60%", "40", "4"]
    assert rows["| " + X.REFERENCES["planner"][0]] == ["–", "100%", "0", "4.5", "100%", "0", "4.39", "0%", "100%", "99% |"]
    assert rows["| " + X.REFERENCES["rule"][0]][4] == "68.5%"
    cached = json.loads((root / "references.json").read_text())      # kept for the next report of this split
    assert cached["split_sha256"] == X.file_digest(split) and cached["references"] == data["references"]
    monkeypatch.setattr(X, "evaluate_reference", lambda item: pytest.fail("a reference was evaluated again"))
    X.generalization(str(root), str(ceiling), [42, 1, 2], split=split)
    assert rows["| 1"][:4] == ["80%", "20", "7", "10%"]                # the recipe's seed 1, under "Every seed"


def test_generalization_with_a_missing_root_is_one_error_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        X.main(["generalization", "--root", str(tmp_path / "none")])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.splitlines() == [
        f"error: --root {tmp_path / 'none'}: no such folder (Table 2's runs: python -m research.experiments table2)"]
def test_every_results_json_says_what_made_it(tmp_path, monkeypatch):
    """write_report's JSON carries provenance(): the commit the code was at, the tracked *.py files
    that differ from it (an untracked or a non-Python file is not the code), the exact command line
    (here pytest's), the machine and the date; outside a git checkout the commit is None."""
    code = tmp_path / "code"
    code.mkdir()
    git = lambda *args: subprocess.run(["git", "-C", str(code), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                                       check=True, capture_output=True, text=True).stdout.strip()
    git("init", "-q")
    (code / "a.py").write_text("x = 1\n")
    (code / "b.md").write_text("b\n")
    git("add", "a.py", "b.md")
    git("commit", "-q", "-m", "a")
    monkeypatch.setattr(X, "ROOT", str(code))
    assert X.provenance()["commit"] == git("rev-parse", "HEAD") and X.provenance()["uncommitted_py"] == []
    (code / "a.py").write_text("x = 2\n")
    (code / "b.md").write_text("c\n")
    (code / "new.py").write_text("")
    monkeypatch.chdir(tmp_path)
    X.write_report("t", ["# t"], {"runs": {}})
    made_by = json.loads((tmp_path / "results" / "t.json").read_text())["made_by"]
    assert made_by["commit"] == git("rev-parse", "HEAD") and made_by["uncommitted_py"] == ["a.py"]
    assert made_by["command"].split()[0] == os.path.basename(sys.orig_argv[0]) and "pytest" in made_by["command"]
    assert made_by["machine"]["cpus"] == os.cpu_count() and made_by["date"][:2] == "20"
    monkeypatch.setattr(X, "ROOT", str(tmp_path / "results"))        # not a git checkout
    assert (X.provenance()["commit"], X.provenance()["uncommitted_py"]) == (None, [])


def test_the_committed_networks_are_a_runs_networks_without_its_optimizer_state(tmp_path, capsys):
    """copy_networks (`python -m research.experiments pretrained`): the copy holds the config, the
    Master and the Worker only, like pretrained/, and evaluates exactly as the run folder does."""
    import dataclasses
    import evaluate
    from train import make_networks, save_checkpoint
    run = tmp_path / "run"                  # an untrained run folder: its networks, and the state of its optimizers
    run.mkdir()
    cfg = dataclasses.asdict(train.Config(**train.PRESETS["recipe"], out=str(run)))
    master, worker = make_networks(cfg)
    save_checkpoint(str(run), {"config": cfg, "master": master.state_dict(), "worker": worker.state_dict(),
                               "master_optimizer": {"lr": 1.0}, "episode": 7})
    (run / "config.json").write_text(json.dumps(cfg))
    (run / "summary.json").write_text("{}")
    X.copy_networks(str(run), str(tmp_path / "copy"))
    assert set(torch.load(tmp_path / "copy" / "checkpoint.pt", weights_only=True)) == {"config", "master", "worker"}
    assert sorted(p.name for p in (tmp_path / "copy").iterdir()) == ["checkpoint.pt", "config.json", "summary.json"]
    capsys.readouterr()
    outputs = [evaluate.main([str(folder), "--episodes", "3", "--json"]) or capsys.readouterr().out
               for folder in (run, tmp_path / "copy")]
    assert outputs[0] == outputs[1]


# --- the levers (`python -m research.experiments levers`, docs/levers.md) ----------------------------
def test_each_lever_variant_is_the_levers_baseline_plus_its_flags_and_lever_d_starts_from_the_planner(
        tmp_path, monkeypatch):
    """Every lever run trains the recipe on the train split (G); a lever differs from lever-base by
    its own flags, its control by --no-master. lever-d's run is started from the planner
    imitation of the same seed, trained first (train_run's commands, recorded, nothing trained)."""
    assert X.LEVERS[:2] == ["lever-base", "lever-base-no-master"] and len(X.LEVERS) == 23
    for variant in X.LEVERS:
        flags = X.VARIANTS[variant][1]
        assert flags[:2] == X.G and ("--no-master" in flags) == variant.endswith("-no-master"), variant
    assert X.VARIANTS["lever-a"][1] == [*X.G, "--differentiable-proto"]
    assert X.VARIANTS["lever-c-no-master"][1] == [*X.G, "--prioritized-scenarios", "--no-master"]
    assert "lever-a-no-master" not in X.VARIANTS       # it trains the Master: no control of its own
    assert X.VARIANTS["lever-g"][1] == [*X.G, "--route-obs"]
    assert X.VARIANTS["lever-all-g"][1] == [*X.VARIANTS["lever-all"][1], "--route-obs"]
    assert X.VARIANTS["lever-all-g-no-master"][1] == [*X.VARIANTS["lever-all-no-master"][1][:-1], "--route-obs",
                                                      "--no-master"]
    commands = []
    monkeypatch.setattr(X.subprocess, "run", lambda cmd, **kwargs: commands.append(cmd) or X.subprocess.CompletedProcess(cmd, 0))
    X.train_run(("lever-d", 7, str(tmp_path / "lever-d-seed7")))
    start = str(tmp_path / "lever-imitate-planner-seed7")
    assert [c[c.index("--out") + 1] for c in commands] == [start, str(tmp_path / "lever-d-seed7")]
    assert commands[0][-9:] == ["--preset", "paper", "--imitate", "--teacher", "planner", "--imitate-episodes", "3000", *X.G]
    assert commands[1][-2:] == ["--init-from", start]


@pytest.mark.slow
def test_every_variants_flags_are_a_valid_config_of_the_command_that_trains_it(tmp_path):
    """Each MAPS variant's flags parse as a config of its entry (X.entry): train.py's when it has
    them all, else research.train's; the baselines take none."""
    for variant, (_, flags) in X.VARIANTS.items():
        command = X.entry(variant)
        if command[-1].endswith("train.py"):
            train.parse_args([*flags, "--out", str(tmp_path / variant)])
        elif command == ["-m", "research.train"]:
            research_train.parse_args([*flags, "--out", str(tmp_path / variant)])
        else:
            assert flags == [] and variant in X.ENTRY
    assert X.entry("recipe")[-1].endswith("train.py") and X.entry("lever-a") == ["-m", "research.train"]


@pytest.mark.slow
def test_the_levers_command_sweeps_the_lever_variants_into_runs_levers_with_200_evaluation_episodes(monkeypatch):
    """`python -m research.experiments levers` is investigate over LEVERS, with its own root and report
    (results/levers.md, not investigation.md) and the 200 evaluation episodes."""
    calls = []
    monkeypatch.setattr(X, "run_variants", lambda *args: calls.append(args) or {})
    for name in ("plot_learning_curves", "summary_table", "variant_tables"):
        monkeypatch.setattr(X, name, lambda *args: [])
    monkeypatch.setattr(X, "write_report", lambda name, lines, data: calls.append((name, lines[0])))
    assert X.main(["levers", "--no-train"]) == 0
    assert calls[0] == (X.LEVERS, [42, 1, 2], 2, "runs/levers", False, None, 200, X.REPORTS["levers"][4])
    assert calls[1] == ("levers", "# The levers for generalization: the tables")


def test_the_constant_policies_fail_every_configuration_of_the_72():
    """The 72 need coordination, so neither constant policy solves any of them: always accelerating
    crashes every episode, always decelerating crashes or times out (the signatures the doc tables
    name collapsed seeds by)."""
    constant = X.constant_policies(6)
    accelerate, decelerate = constant["always accelerate"], constant["always decelerate"]
    assert accelerate["episodes"] == decelerate["episodes"] == 6 and accelerate["learners"] == 3
    assert accelerate["success_rate"] == decelerate["success_rate"] == 0.0
    assert accelerate["collisions"] == 6 and decelerate["collisions"] + decelerate["timeouts"] == 6


# --- the default (`python -m research.experiments default`, docs/default.md) ---------------------------
def test_the_default_variants_are_the_default_preset_on_one_core_with_one_lever_removed_each():
    """Each variant of the default study trains `--preset default --cores 1` (the same numbers as
    `python train.py`'s `--cores 2`) with at most one lever removed or its Master taken away; the
    flags parse to the default's settings but for that one."""
    base = train.parse_args([*X.VARIANTS["default"][1], "--out", "x"])[0]
    assert X.VARIANTS["default"][1] == ["--preset", "default", "--cores", "1"] and X.entry("default")[-1].endswith("train.py")
    assert (base.batch_size, base.episodes_per_cycle, base.play_ahead, base.cores) == (1024, 55000, True, 1)
    changed = {"default-no-master": {"master": False}, "default-on-policy": {"play_ahead": False},
               "default-bs2048": {"batch_size": 2048}, "default-10k": {"episodes_per_cycle": 10000}}
    for variant, settings in changed.items():
        cfg = train.parse_args([*X.VARIANTS[variant][1], "--out", "x"])[0]
        assert {k: v for k, v in vars(cfg).items() if vars(base)[k] != v} == settings, variant
    assert X.DEFAULT_STUDY == ["default", *changed, "recipe"]
    assert X.TABLE2[:3] == ["default", "default-no-master", "recipe"] and set(X.TABLE2) <= set(X.TABLE2_NAMES)
    assert X.PAPER_TABLE2["default"] == X.PAPER_TABLE2["recipe"]


def default_study_results(root="runs/default", every=()):
    """Made-up results of the default study: two seeds of the default (SR 0.9 and 0.7) and one of
    the recipe (SR 0.5), and one of each variant of `every`, as evaluate_run returns them."""
    run = lambda sr, wall, cpu, episodes: {
        "k3": metrics(sr, round(100 * (1 - sr)), 6.0, 100), "k5": metrics(sr / 2, 0, 6.0, 100),
        "zero": metrics(0.3, 0, 6.0, 100), "random": metrics(0.2, 0, 6.0, 100),
        "train": {"train_episodes": episodes, "phase1_episodes": 0, "wall_seconds": wall, "cpu_seconds": cpu,
                  "train_collisions": 10, "first900_collisions": 5, "episodes_to_sr50": 600}}
    results = {f"{root}/default-seed42": run(0.9, 300.0, 290.0, 55000), f"{root}/default-seed1": run(0.7, 310.0, 300.0, 55000),
               f"{root}/recipe-seed42": run(0.5, 60.0, 58.0, 10000)}
    return {**results, **{f"{root}/{v}-seed42": run(0.6, 100.0, 100.0, 10000) for v in every}}


def test_the_default_summary_has_a_row_per_variant_with_runs_mean_and_interval_over_seeds():
    """SR 0.9 and 0.7: 80 ± 127% (t_{0.975, 1} = 12.71, std 0.141); collisions 10 and 30 in 100;
    z zero and random, zero-shot, episodes, wall and CPU seconds; a variant with no runs has no row."""
    lines = X.default_summary(X.DEFAULT_STUDY, default_study_results())
    assert lines[0] == ("| variant | seeds | eval SR | eval collisions / 100 | SR, z zero | SR, z random | zero-shot SR (5) | "
                        "training episodes | train wall [s] | train CPU [s] |")
    assert lines[2:] == [
        "| the default (`python train.py`) | 42, 1 | 80 ± 127% | 20 ± 127 | 30% | 20% | 40 ± 64% | 55,000 | 305 ± 64 | "
        "295 ± 64 |",
        "| the studies' recipe (`--preset recipe`) | 42 | 50% | 50 | 30% | 20% | 25% | 10,000 | 60 | 58 |"]


def test_the_default_command_sweeps_the_default_study_into_runs_default_over_5_seeds(monkeypatch, tmp_path):
    """`python -m research.experiments default` is investigate over DEFAULT_STUDY with its own root,
    report (results/default.md, its summary first) and seeds 42 1 2 3 4, 100 evaluation episodes."""
    calls = []
    others = X.DEFAULT_STUDY[1:-1]
    monkeypatch.setattr(X, "run_variants", lambda *args: calls.append(args) or default_study_results(every=others))
    monkeypatch.setattr(X, "plot_learning_curves", lambda *args: calls.append(("curves", args[0], args[3])))
    monkeypatch.setattr(X, "constant_policies", lambda episodes: {})
    monkeypatch.setattr(X, "write_report", lambda name, lines, data: calls.append((name, lines, data)))
    assert X.main(["default", "--no-train"]) == 0
    assert calls[0] == (X.DEFAULT_STUDY, [42, 1, 2, 3, 4], 2, "runs/default", False, None, 100, None)
    assert calls[1] == ("curves", X.DEFAULT_STUDY, "results/default_curves.png")
    name, lines, data = calls[2]
    assert name == "default" and lines[0] == "# The default of `python train.py`: the tables"
    summary = X.default_summary(X.DEFAULT_STUDY, default_study_results(every=others))
    assert len(summary) == 2 + len(X.DEFAULT_STUDY) and "\n".join(summary) in "\n".join(lines)
    assert "2 at a time (`--jobs 2`)" in "\n".join(lines) and data["runs"] == default_study_results(every=others)


# --- the README's GIF: an episode in which a learner yields ----------------------------------------------
def test_paths_cross_where_their_lanes_through_the_intersection_meet():
    """From N straight: E's straight crosses it, S's straight runs beside it (the opposite lane),
    W's right turn joins its exit; one approach's paths follow each other, they do not cross."""
    assert X.routes_cross(("N", "straight"), ("E", "straight")) and X.routes_cross(("N", "left"), ("S", "straight"))
    assert not X.routes_cross(("N", "straight"), ("S", "straight")) and not X.routes_cross(("N", "right"), ("S", "right"))
    assert X.routes_cross(("N", "straight"), ("W", "right"))
    assert not X.routes_cross(("N", "straight"), ("N", "left"))


def state(distance, speed, crossed=False):
    """One learner at one decision, `distance` m west of the centre."""
    return {"position": (-distance, 0.0), "speed": speed, "crossed": crossed}


def test_a_learner_yields_when_it_slows_down_for_a_nearer_one_on_a_crossing_path_that_crosses_first():
    """Learner 0 (W straight) brakes from 20 to 15 m/s while learner 1 (N straight, crossing it) is
    nearer the centre; 1 reaches its exit lane at decision 2, 0 at 4: 0 yields to 1 from decision 0.
    Learner 2 (E right) never meets 0. Without the braking, with 1 crossing after 0, with 1 farther
    out, or with paths that do not cross, nobody yields."""
    routes = [("W", "straight"), ("N", "straight"), ("E", "right")]
    speeds = [20, 15, 12, 16, 20]
    trajectory = [[state(40 - 8 * t, speeds[t], t >= 4), state(20 - 12 * t, 20, t >= 2), state(60, 20, t >= 3)]
                  for t in range(5)]
    assert X.first_yield(routes, trajectory) == (0, 1, 0)
    steady = [[{**s, "speed": 20} if i == 0 else s for i, s in enumerate(step)] for step in trajectory]
    assert X.first_yield(routes, steady) is None
    late = [[step[0], {**step[1], "crossed": t >= 4 and step[1]["crossed"]}, step[2]] for t, step in enumerate(trajectory)]
    late[-1][1]["crossed"] = True          # 1 reaches its exit lane with 0, not before it
    assert X.first_yield(routes, late) is None
    farther = [[step[0], {**step[1], "position": (-100.0, 0.0)}, step[2]] for step in trajectory]
    assert X.first_yield(routes, farther) is None
    assert X.first_yield([routes[0], ("E", "straight"), routes[2]], trajectory) is None      # parallel to W's


YIELD = S.Scenario("yield", (S.V("W", 40, "straight", True), S.V("N", 10, "straight", True),
                             S.V("E", 60, "right", True)))     # three learners: W's path crosses N's


def brake_first(obs, env):
    """Learner 0 decelerates for the first two decisions, every other learner accelerates throughout."""
    actions = np.full(env.n_learners, E.ACCELERATE)
    if env.steps < 2:
        actions[0] = E.DECELERATE
    return actions


def test_the_gif_seed_is_the_first_solved_episode_in_which_a_learner_yields(monkeypatch):
    """On highway-env, the scripted learner 0 from W brakes while learner 1 from N crosses first:
    the traced episode is solved and first_yield finds 0 yielding to 1; first_yielding_seed returns
    seed 0 and who yields to whom. Always accelerating solves it with no yield: one error line."""
    info, routes, trajectory = X.traced_episode(E.IntersectionEnv([YIELD], 3), brake_first, 0)
    assert info["success"] and routes == [("W", "straight"), ("N", "straight"), ("E", "right")]
    assert len(trajectory) == info["steps"] + 1 and trajectory[0][0]["speed"] == 20.0
    assert X.first_yield(routes, trajectory) == (0, 1, 0)
    monkeypatch.setattr(X.S, "configurations", lambda: [YIELD])
    monkeypatch.setattr(X, "load_policy", lambda dest: ({"learners": 3}, brake_first))
    assert X.first_yielding_seed("run") == (0, {"learner": 0, "approach": "W", "turn": "straight", "step": 0,
                                                "to": {"learner": 1, "approach": "N", "turn": "straight"}})
    monkeypatch.setattr(X, "load_policy", lambda dest: ({"learners": 3}, lambda obs, env: np.ones(3, int)))
    with pytest.raises(SystemExit) as stop:
        X.first_yielding_seed("run", seeds=2)
    assert stop.value.code == "error: run: in none of the first episodes of seeds 0-1 that the networks solve does a learner yield"
