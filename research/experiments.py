"""Regenerate the reported results over seeds: Table 2, the investigation, generalization, the levers.

    python -m research.experiments table2                 # 5 seeds x every method of Table 2, 2 processes
    python -m research.experiments table2 --seeds 42 1    # fewer seeds, for a quick look
    python -m research.experiments investigate            # the recipe variants of results/investigation.md
    python -m research.experiments investigate --variants prototype no-master --seeds 42
    python -m research.experiments table2 --ray HOST:6379 # on a Ray cluster (pip install ray; shared storage)
    python -m research.experiments generalization         # Table 2's runs, the ceiling, the rule policy and
                                                          # the planner on the 72 and on the 200 of
                                                          # splits/test.json
    python -m research.experiments levers                 # the levers and their no-Master controls
                                                          # (docs/levers.md)
    python -m research.experiments default                # python train.py's default, each of its levers
                                                          # removed, and its no-Master control (docs/default.md)

Each run is `python train.py --seed S --out runs/table2/<variant>-seedS [flags]` (with research
flags `python -m research.train`, the baselines `python -m baselines.<algo>`), skipped when its
folder already holds a finished run and continued from its checkpoint (`--resume`) when it holds
an interrupted MAPS run of the same flags; each is then evaluated deterministically (evaluate.py:
100 episodes, seed 0) with 3 learners, with 5 (zero-shot, §5.3) and, for MAPS, with z replaced
by random and zero (§5.2.1). Writes results/<command>.md (every seed, then the mean and a 95%
confidence interval over seeds) and .json; `python -m research.tables` then renders the doc
tables from them. `generalization` trains nothing: it evaluates the finished runs it finds, adding
to each run's cached evaluations (evaluation.json) every configuration of the test split once,
with 3 and 5 learners. Its ceiling rows are `python -m research.train --preset paper --imitate
--teacher planner --scenarios splits/train.json --seed S --out runs/ceiling/imitate-planner-seedS`
and the same with `--no-master` into runs/ceiling/imitate-planner-no-master-seedS.
"""
import contextlib
import dataclasses
import datetime
import functools
import hashlib
import importlib.metadata
import itertools
import json
import os
import platform
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch

import env as E
import scenarios as S
import train
import vector_env as V
from evaluate import env_classes, evaluate, evaluate_vector, load_policy, make_env, run_algo
from research import train as research_train
from train import (SEEDS, InputError, Parser, atomic_write, entry_point, fail, load_checkpoint, moving_average, number,
                   read_episodes, success_rate)
from tools import planner
from tools.generator import by_class
from tools.rule import rule_policy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # train.py, research/ and baselines/,
# wherever the sweep runs from

R = ["--preset", "recipe"]        # the studies' recipe: every study below trains on top of it
D = ["--preset", "default", "--cores", "1"]   # python train.py's default, on one core: the same numbers as its
# --cores 2, and two such runs train at a time on a 2-core machine
P = ["--preset", "prototype"]     # the flags the prototype-based runs were made with
G = ["--scenarios", os.path.join(ROOT, "splits", "train.json")]    # the levers train on the train split
ALL = ["--differentiable-proto", "--central-value", "--prioritized-scenarios", "--log-std-init", "-2.3",
       "--vary-learners"]     # levers a, b, c, e and f
LEVERS_FLAGS = {   # name: (title, train.py flags on top of the recipe and G, has a no-Master control?)
    "base": ("the recipe on the train split: the levers' baseline", [], True),
    "a": ("lever a: the differentiable proto-plan (`--differentiable-proto`; DIAL, CommNet)", ["--differentiable-proto"],
          False),
    "b": ("lever b: the centralized value with value normalization (`--central-value`; MAPPO)", ["--central-value"], True),
    "c": ("lever c: prioritized configurations (`--prioritized-scenarios`; PLR)", ["--prioritized-scenarios"], True),
    "d": ("lever d: planner imitation, then RL (`--init-from` the lever-imitate-planner run of the seed; "
          "`--no-obs-norm`, as the imitation has none)", ["--no-obs-norm"], True),
    "d-cold": ("lever d's control: the same flags (`--no-obs-norm`) from scratch", ["--no-obs-norm"], False),
    "e": ("lever e: the Master's exploration std 0.1 (`--log-std-init -2.3`)", ["--log-std-init", "-2.3"], False),
    "f": ("lever f: 1..5 learners per episode (`--vary-learners`)", ["--vary-learners"], True),
    "long": ("the levers' baseline with 5x the budget: 50,000 episodes (`--episodes-per-cycle 50000`)",
             ["--episodes-per-cycle", "50000"], False),
    "all": ("levers a, b, c, e and f together", ALL, True),
    "g": ("diagnostic g: every vehicle's route observed (`--route-obs`; not the paper's observation)", ["--route-obs"],
          True),
    "h": ("diagnostic h: each Worker's policy also reads s^M (`--worker-sees-all`; not the paper's Worker)",
          ["--worker-sees-all"], True),
    "h-long": ("diagnostic h with 5x the budget (`--worker-sees-all --episodes-per-cycle 50000`)",
               ["--worker-sees-all", "--episodes-per-cycle", "50000"], False),
    "all-g": ("levers a, b, c, e and f together, and diagnostic g (`--route-obs`)", [*ALL, "--route-obs"], True),
}
VARIANTS = {   # name: (title, train.py flags); python train.py with no flags is "default" (on two cores)
    "default": ("MAPS, the default (`python train.py`: the recipe with minibatch 1,024, 55,000 episodes, each batch "
                "played ahead; trained here with `--cores 1`, two runs at a time, the same numbers as its `--cores 2`)",
                D),
    "default-no-master": ("the default's Workers trained with no Master (`--no-master`: z = 0)", [*D, "--no-master"]),
    "default-on-policy": ("the default without playing ahead (each batch played after the previous update: "
                          "`--no-play-ahead`)", [*D, "--no-play-ahead"]),
    "default-bs2048": ("the default with the recipe's minibatch 2048", [*D, "--batch-size", "2048"]),
    "default-10k": ("the default with the recipe's 10,000 episodes", [*D, "--episodes-per-cycle", "10000"]),
    "set": ("the default with the set Master (research/set_master.py)", [*D, "--master-arch", "set"]),
    "default-fresh": ("the default, a fresh configuration every episode", [*D, "--scenarios", "fresh"]),
    "set-on-policy": ("the default with the set Master, not played ahead",
                      [*D, "--master-arch", "set", "--no-play-ahead"]),
    "set-fresh-on-policy": ("the default with the set Master, not played ahead, a fresh configuration every episode",
                            [*D, "--master-arch", "set", "--scenarios", "fresh", "--no-play-ahead"]),
    "paper": ("MAPS, the paper's configuration (`--preset paper`)", ["--preset", "paper"]),
    "imitate": ("MAPS by imitation of the rule policy (`--preset paper --imitate`; not the paper's method)",
                ["--preset", "paper", "--imitate"]),
    "imitate-no-master": ("imitation with no Master (`--imitate --no-master`: z = 0, the Worker's own state "
                          "only)", ["--preset", "paper", "--imitate", "--no-master"]),
    "imitate-then-rl": ("demonstrations followed by RL: the recipe with SB3's proto-plan std 1 and without "
                        "observation normalization (the imitation has none), 3,000 episodes, started from the "
                        "`--imitate` run of the same seed (`--init-from`)",
                        [*R, "--log-std-init", "0", "--no-obs-norm", "--episodes-per-cycle", "3000"]),
    "imitate-then-rl-low-std": ("demonstrations followed by RL as above, with the recipe's proto-plan std 0.2",
                                [*R, "--no-obs-norm", "--episodes-per-cycle", "3000"]),
    "recipe": ("the studies' recipe (`--preset recipe`: normalization, entropy 0.01, no Phase 1, joint "
               "updates, 10k episodes, proto-plan std 0.2, and 256-episode batches, minibatch 2048, 10 epochs, lr "
               "1e-3)", R),
    "prototype": ("the prototype's recipe (`--preset prototype`: the recipe with proto-plan std 1 and 32-episode "
                  "batches, minibatch 256, 5 epochs, lr 3e-4)", P),
    "no-master": ("the recipe's Workers trained with no Master (`--no-master`: z = 0)", [*R, "--no-master"]),
    # the recipe with one of its changes to the paper's configuration undone (docs/investigation.md)
    "recipe-std1": ("the recipe with SB3's proto-plan std 1 (`--log-std-init 0`)", [*R, "--log-std-init", "0"]),
    "recipe-32": ("the recipe with the prototype's batches: an update every 32 episodes, minibatch 256, 5 epochs, "
                  "lr 3e-4 (`--preset prototype --log-std-init -1.6`)", [*P, "--log-std-init", "-1.6"]),
    "recipe-no-norm": ("the recipe without normalization (`--no-obs-norm --no-reward-norm`)",
                       [*R, "--no-obs-norm", "--no-reward-norm"]),
    "recipe-paper-ppo": ("the recipe with the paper's PPO settings (lr 0.005, update every 2 episodes, 10 epochs, "
                         "minibatch 32)", [*R, "--learning-rate", "0.005", "--episodes-per-update", "2", "--n-epochs",
                                           "10", "--batch-size", "32"]),
    "recipe-ent0": ("the recipe with no entropy bonus (`--ent-coef 0`, SB3's default)", [*R, "--ent-coef", "0"]),
    "recipe-alg1": ("the recipe with the paper's protocol: Phase 1, then Algorithm 1's alternation over 3 cycles "
                    "of 3333 episodes", [*R, "--phase1", "--schedule", "alternate", "--cycles", "3",
                                         "--episodes-per-cycle", "3333"]),
    "recipe-900": ("the recipe stopped at the paper's 900 episodes", [*R, "--episodes-per-cycle", "900"]),
    "recipe-2000": ("the recipe stopped at 2,000 episodes", [*R, "--episodes-per-cycle", "2000"]),
    # other variations of the recipe
    "recipe-team-reward": ("the recipe with every Worker paid the Master's min reward (`--worker-reward team`)",
                           [*R, "--worker-reward", "team"]),
    "recipe-master-ent0": ("the recipe with no entropy bonus on the Master (`--master-ent-coef 0`)",
                           [*R, "--master-ent-coef", "0"]),
    "recipe-std0.1": ("the recipe with proto-plan std 0.1 (`--log-std-init -2.3`)", [*R, "--log-std-init", "-2.3"]),
    "recipe-squash": ("the recipe with a squashed Gaussian z (`--squash`: z = tanh(u))", [*R, "--squash"]),
    "paper-long": ("the paper's configuration with 10x the budget (`--episodes-per-cycle 3000`)",
                   ["--preset", "paper", "--episodes-per-cycle", "3000"]),
    "paper-squash": ("the paper's configuration with a squashed Gaussian z (`--squash`)",
                     ["--preset", "paper", "--squash"]),
    "paper-low-std": ("the paper's configuration with less proto-plan noise (`--log-std-init -1.6`)",
                      ["--preset", "paper", "--log-std-init", "-1.6"]),
    # the baselines of Table 2, 900 episodes each
    "qmixwd": ("QMIXwD (`python -m baselines.qmixwd`; its 100 demonstration episodes are not counted)", []),
    "vn-maddpg": ("VN-MADDPG (`python -m baselines.vn_maddpg`)", []),
    # the analyses of §5.2 and §3.5.2 (research/analyses.py); "single-phase" (§5.2.3): 3 learners from the
    # start, no Phase 1, joint updates, 5,000 episodes (half the recipe's budget)
    "mean": ("the recipe with the mean Master reward (`--master-reward mean`, §3.5.2)",
             [*R, "--master-reward", "mean"]),
    **{f"d{d}": (f"the recipe, single-phase 5,000 episodes, d = {d}",
                 [*R, "--proto-dim", str(d), "--episodes-per-cycle", "5000"]) for d in (2, 4, 8, 16)},
    # the levers (docs/levers.md): the recipe on the train split, one lever each, and the no-Master control
    # wherever the lever applies without a Master; `python -m research.experiments levers`
    **{f"lever-{name}{control}": (f"{title}{' with no Master (`--no-master`)' if control else ''}",
                                  [*G, *(f for f in flags if not (control and f == "--differentiable-proto")),
                                   *(["--no-master"] if control else [])])
       for name, (title, flags, controlled) in LEVERS_FLAGS.items()
       for control in (("", "-no-master") if controlled else ("",))},
    **{f"lever-imitate-planner{control}": (f"the planner imitated on the train split{', no Master' if control else ''}, "
                                           "lever-d's start", ["--preset", "paper", "--imitate", "--teacher", "planner",
                                                               "--imitate-episodes", "3000",
                                                               *G, *(["--no-master"] if control else [])])
       for control in ("", "-no-master")},
    **{f"lever-imitate-rule{k}": (f"the rule policy imitated on the train split{t} (a supervised ceiling of the "
                                  "diagnostics)", ["--preset", "paper", "--imitate", *G, *flags])
       for k, t, flags in (("", "", []), ("-sees-all", ", each Worker also reading s^M", ["--worker-sees-all"]),
                           ("-sees-all-3000", ", each Worker also reading s^M, 3,000 episodes",
                            ["--worker-sees-all", "--imitate-episodes", "3000"]))},
}
ENTRY = {"qmixwd": ["-m", "baselines.qmixwd"], "vn-maddpg": ["-m", "baselines.vn_maddpg"]}   # else entry()
RESEARCH_FLAGS = {f"--{prefix}{f.name.replace('_', '-')}" for f in dataclasses.fields(research_train.Config)
                  if f.name not in {g.name for g in dataclasses.fields(train.Config)} for prefix in ("", "no-")}
TABLE2 = ["default", "default-no-master", "recipe", "paper", "no-master", "qmixwd", "vn-maddpg", "imitate",
          "imitate-no-master"]
TABLE2_NAMES = {"default": "MAPS, the default (`python train.py`)",
                "default-no-master": "no Master (the default's Workers with z = 0)",
                "recipe": "MAPS, the studies' recipe (`--preset recipe`, 10,000 episodes)",
                "paper": "MAPS, the paper's configuration (`--preset paper`)",
                "no-master": "no Master (the recipe's Workers with z = 0)", "qmixwd": "QMIXwD",
                "vn-maddpg": "VN-MADDPG", "imitate": "MAPS by imitation (`--imitate`; a diagnostic)",
                "imitate-no-master": "imitation with no Master (`--imitate --no-master`)"}
PAPER_TABLE2 = {"default": (21, 0, 7.8), "recipe": (21, 0, 7.8), "paper": (21, 0, 7.8),   # §5.1: CC, eval
                "qmixwd": (147, 31, 13.2), "vn-maddpg": (132, 35, 12.7)}                 # collisions, ATT
INVESTIGATION = ["recipe", "no-master", "recipe-std1", "recipe-32", "recipe-no-norm", "recipe-paper-ppo", "recipe-ent0",
                 "recipe-alg1"]   # the recipe and its ablations
LEVERS = [v for v in VARIANTS if v.startswith("lever-") and not v.startswith("lever-imitate")]   # the sweep's runs
INIT_FROM = {"imitate-then-rl": "imitate", "imitate-then-rl-low-std": "imitate", "lever-d": "lever-imitate-planner",
             "lever-d-no-master": "lever-imitate-planner-no-master"}   # variant: the variant it starts from
# how `python train.py`'s default was chosen (docs/default.md): the default, each of its levers removed in turn
# (playing ahead, minibatch 1,024, 55,000 episodes), its no-Master control and the studies' recipe
DEFAULT_STUDY = ["default", "default-no-master", "default-on-policy", "default-bs2048", "default-10k", "recipe"]
REPORTS = {   # command: report, title, write-up, evaluation episodes, the unseen split it is also evaluated on
    "investigate": ("investigation", "Investigation runs", "docs/investigation.md", 100, None),
    "levers": ("levers", "The levers for generalization", "docs/levers.md", 200, os.path.join(ROOT, "splits", "test.json")),
    "default": ("default", "The default of `python train.py`", "docs/default.md", 100, None)}
CURVES = {"investigate": INVESTIGATION,          # the variants drawn in results/<report>_curves.png
          "levers": ["lever-base", "lever-base-no-master", "lever-a", "lever-all", "lever-g", "lever-h", "lever-long",
                     "lever-h-long"],
          "default": DEFAULT_STUDY}
STUDY_SEEDS = {"investigate": [42, 1, 2], "levers": [42, 1, 2], "default": [42, 1, 2, 3, 4]}   # each study's --seeds
T_95 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26}  # t_{0.975, n-1}


def entry(variant, flags=None):
    """The command that trains a variant: a baseline's module, `python -m research.train` for flags
    that only it has, else train.py. flags: the run's train flags (default VARIANTS')."""
    if variant in ENTRY:
        return ENTRY[variant]
    research = RESEARCH_FLAGS & set(VARIANTS[variant][1] if flags is None else flags) or variant in INIT_FROM
    return ["-m", "research.train"] if research else [os.path.join(ROOT, "train.py")]


def resumable(out, command, args):
    """Whether `out` holds the checkpoint of an unfinished MAPS run that the training command
    (`command`, entry()'s) with `args` started: an interrupted run of a study continues from it
    (--resume: the numbers of a run never interrupted) instead of starting over (--force), as
    one whose flags were others does. A baseline's run (900 episodes) always starts over."""
    parse = {"train.py": train.parse_args, "research.train": research_train.parse_args}.get(
        os.path.basename(command[-1]))
    if parse is None or not os.path.isfile(f"{out}/checkpoint.pt"):
        return False
    try:
        return load_checkpoint(out, config=None)["config"] == dataclasses.asdict(parse(args)[0])
    except InputError:           # a checkpoint that does not load: start over
        return False


def train_run(args):
    """Train one (variant, seed, out) unless out has finished; (variant, seed, out, flags): with
    these train flags instead of VARIANTS[variant]'s (research.scaling's runs)."""
    variant, seed, out, *given = args
    flags = list(given[0] if given else VARIANTS[variant][1])
    if variant in INIT_FROM:                     # starts from another variant's run of the same seed
        start = INIT_FROM[variant]
        flags += ["--init-from", train_run((start, seed, f"{os.path.dirname(out)}/{start}-seed{seed}"))]
    if not os.path.isfile(f"{out}/summary.json"):
        args = ["--seed", str(seed), "--out", out, "--no-progress", "--force", *flags]
        command = entry(variant, flags)
        cmd = [sys.executable, *command, *(["--resume", out] if resumable(out, command, args) else args)]
        path = os.pathsep.join(p for p in (ROOT, os.environ.get("PYTHONPATH")) if p)
        proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": path})
        if proc.returncode in (130, -signal.SIGINT):
            raise KeyboardInterrupt
        if proc.returncode:
            last = (proc.stderr.strip().splitlines() or ["no message"])[-1]
            fail(f"the run {out} failed (exit status {proc.returncode}): {last}")
    return out


def file_digest(path):
    """SHA-256 of a file's bytes: what a cached evaluation on a scenario file was made with."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def evaluate_conditions(out, conditions, scenarios, episodes, seed, each=False):
    """{name: §4.4 metrics} of run folder `out` under each (name, learners or None for the run's,
    proto) condition, on `scenarios` (evaluate.evaluate's episodes, seed and each)."""
    results = {}
    with torch.no_grad():
        for name, learners, proto in conditions:
            cfg, policy = load_policy(out, proto, seed)
            env = make_env(cfg, scenarios, learners)
            results[name] = evaluate(env, policy, episodes, seed, each)
    return results


K_CONDITIONS = [("k3", None, "trained"), ("k5", 5, "trained")]    # 3 learners (the run's), 5 (zero-shot)


def evaluate_classes(cfg, policy, path, batched=None):
    """{class: §4.4 metrics, without the per-episode rewards} of a deterministic policy (of a run
    with config cfg, its learners; {} for a reference: 3) on each class of a file that
    `python -m tools.generator --generate N --all-classes` wrote (splits/fresh.json: configurations
    like those `--scenarios fresh` trains on), each configuration once, on the vector env (the same numbers as
    highway-env's, checked at the start; on highway-env if they are not). batched: as
    evaluate.evaluate_vector's."""
    classes, learners = by_class(path), cfg.get("learners", 3)
    envs = env_classes(cfg)
    vector = V.check_against_highway([s for group in classes.values() for s in group], learners, envs=envs)
    results = {}
    with torch.no_grad():
        for name, scenarios in classes.items():
            env = make_env(cfg, scenarios, learners)
            results[name] = brief(evaluate_vector(env, policy, None, 0, True, batched, envs[1]) if vector
                                  else evaluate(env, policy, None, 0, True))
    return results


def evaluate_run(out, episodes=100, seed=0, split=None, fresh=None):
    """The evaluations reported for one run folder: on the 72, `episodes` uniform draws with `seed`,
    with 3 learners ("k3"), 5 ("k5", zero-shot, §5.3) and, for MAPS, z random and zero (§5.2.1);
    with `split` (a scenario file: splits/test.json) also each of its configurations once, with 3
    and 5 learners (results["split"]: {"k3", "k5"}); with `fresh` (splits/fresh.json) each of its
    configurations once with the run's learners, per class (evaluate_classes; results["fresh"]).
    They are kept in the run's evaluation.json and reused while that is newer than checkpoint.pt
    and was made with the same episodes and seed (a file's: the same content, by SHA-256); what is
    missing is added."""
    torch.set_num_threads(1)
    cache, key = f"{out}/evaluation.json", {"episodes": episodes, "seed": seed}
    saved, changed = {}, False
    if os.path.isfile(cache) and os.path.getmtime(cache) >= os.path.getmtime(f"{out}/checkpoint.pt"):
        with open(cache) as f:
            saved = json.load(f)
    if saved.get("key") != key:
        conditions = list(K_CONDITIONS)
        if run_algo(out) == "maps":                  # the proto-plan ablation (§5.2.1)
            conditions += [("random", None, "random"), ("zero", None, "zero")]
        saved = {"key": key, "results": evaluate_conditions(out, conditions, S.configurations(), episodes, seed)}
        changed = True
    results = dict(saved["results"])
    files = {"split": (split, lambda: evaluate_conditions(out, K_CONDITIONS, S.load_scenarios(split), None, seed,
                                                          each=True)),
             "fresh": (fresh, lambda: evaluate_classes(*load_policy(out, "trained", seed), fresh))}
    for name, (path, evaluation) in files.items():
        if path:
            path_key = {"sha256": file_digest(path)}
            if saved.get(name, {}).get("key") != path_key:
                saved[name] = {"key": path_key, "results": evaluation()}
                changed = True
            results[name] = saved[name]["results"]
    if changed:
        atomic_write(cache, lambda f: json.dump(saved, f))
    with open(f"{out}/summary.json") as f:
        results["train"] = json.load(f)
    phase2 = [r for r in read_episodes(f"{out}/episodes.csv") if r["phase"] != "phase1"]
    results["train"]["first900_collisions"] = sum(int(r["collision"]) for r in phase2[:900])
    sr = moving_average([int(r["success"]) for r in phase2], 500)
    reached = np.flatnonzero(sr[499:] >= 0.5) if len(sr) >= 500 else []
    results["train"]["episodes_to_sr50"] = int(reached[0]) + 500 if len(reached) else float("nan")
    return results


def fmt(x, digits=3):
    """A table cell: thousands as whole numbers with commas, the rest to `digits` significant digits."""
    return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.{digits}g}"


def mean_ci(values):
    """'mean ± half-width of the 95% t interval' over the non-NaN values."""
    values = np.asarray([v for v in values if v == v], float)
    if len(values) < 2:
        return fmt(values.mean()) if len(values) else "n/a"
    half = T_95.get(len(values) - 1, 1.96) * values.std(ddof=1) / np.sqrt(len(values))
    return f"{fmt(values.mean())} ± {fmt(half, 2)}"


COLUMNS = [("training episodes (Phase 2)", lambda r: r["train"]["train_episodes"]),
           ("training collisions (Phase 2)", lambda r: r["train"]["train_collisions"]),
           ("collisions in its first 900 (paper: 21)", lambda r: r["train"]["first900_collisions"]),
           ("episodes to SR 0.5 (moving 500)", lambda r: r["train"]["episodes_to_sr50"]),
           ("Phase 1 episodes", lambda r: r["train"]["phase1_episodes"]),
           ("eval collisions (100)", lambda r: r["k3"]["collisions"]),
           ("eval SR", lambda r: r["k3"]["success_rate"]),
           ("ATT [steps]", lambda r: r["k3"]["avg_travel_time"]),
           ("R", lambda r: r["k3"]["mean_reward"]),
           ("zero-shot SR (5 learners)", lambda r: r["k5"]["success_rate"]),
           ("SR, z random", lambda r: r.get("random", {}).get("success_rate", np.nan)),
           ("SR, z zero", lambda r: r.get("zero", {}).get("success_rate", np.nan)),
           ("train wall [s]", lambda r: r["train"]["wall_seconds"])]


def in_directory(cwd, fn, item):
    """fn(item) in the driver's working directory cwd, where the relative run folders and train.py are."""
    os.chdir(cwd)
    return fn(item)


interrupted = False     # in a sweep process: Ctrl-C came (outlive_interrupt)


def outlive_interrupt(signum, frame):
    """A sweep process's SIGINT handler: it notes Ctrl-C and lets the process live on, so it ends
    the job in hand (the train.py it started gets the signal too and stops) and starts no other
    (unless_interrupted); a process killed by the signal instead would break the pool before the
    driver handles Ctrl-C. A handler, not SIG_IGN, so the train.py it starts handles Ctrl-C again."""
    global interrupted
    interrupted = True


def unless_interrupted(fn, item):
    """fn(item) in a sweep process, unless Ctrl-C came before the job started."""
    if interrupted:
        raise KeyboardInterrupt
    return fn(item)


@contextlib.contextmanager
def job_pool(jobs, ray_address=None):
    """Where a sweep's runs go: yields map_jobs(fn, items) -> [fn(item) for item in items], computed in
    parallel: in `jobs` local processes, or with ray_address (`--ray [ADDRESS]`) as one Ray task (1 CPU)
    per item on the cluster that ray.init(address=ray_address) joins ("": ray.init(), this machine's Ray,
    started if there is none). ray is optional and imported only then. Ray puts the driver's script
    folder and working directory on the tasks' sys.path, and each task runs in the driver's working
    directory: every node must see the repository and the run folders at the same paths.
    Ctrl-C ends the sweep with one line and exit status 130: the finished runs are kept, a run in
    flight stops at once, an evaluation in flight finishes first, and no queued job starts."""
    try:
        if ray_address is None:
            pool = ProcessPoolExecutor(jobs, initializer=signal.signal, initargs=(signal.SIGINT, outlive_interrupt))
            try:      # Ctrl-C ends each train.py at once and silently (train_run), then the job it ran
                yield lambda fn, items: list(pool.map(functools.partial(unless_interrupted, fn), items))
            finally:
                pool.shutdown(cancel_futures=True)
        else:
            with ray_tasks(ray_address) as map_jobs:
                yield map_jobs
    except KeyboardInterrupt:
        print("\ninterrupted: the finished runs are kept; the same command trains the rest", file=sys.stderr)
        raise SystemExit(130) from None


@contextlib.contextmanager
def ray_tasks(ray_address):
    """job_pool's map_jobs on Ray (ray.init(address=ray_address or None)); one error line without ray
    or for a bad address."""
    try:
        import ray
    except ImportError:
        fail("--ray needs the ray package (pip install ray)")
    try:
        ray.init(address=ray_address or None)
    except (ConnectionError, ValueError, RuntimeError) as e:    # a bad address, or no cluster there
        fail(f"--ray {ray_address}: {str(e).splitlines()[0]}")
    task = ray.remote(in_directory)
    try:
        yield lambda fn, items: ray.get([task.remote(os.getcwd(), fn, item) for item in items])
    finally:
        ray.shutdown()


def add_ray_argument(parser):
    """--ray [ADDRESS] of every command that sweeps (research.experiments table2 and investigate, research.analyses)."""
    parser.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                        help="run on a Ray cluster (pip install ray): ray.init(address=ADDRESS), or with no ADDRESS "
                             "ray.init() (this machine's Ray, started if there is none); --jobs is then unused. The "
                             "runs are subprocesses that write into --root: on a cluster, the repository and --root "
                             "must be on shared storage, at the same path on every node")


def run_variants(variants, seeds, jobs, root, train=True, ray_address=None, episodes=100, split=None, flags=None,
                 fresh=None):
    """Train every (variant, seed) not trained yet, on job_pool(jobs, ray_address), and evaluate each
    run (evaluate_run, `episodes` episodes, and each configuration of `split` and of `fresh` if given).
    train=False only evaluates the runs that exist. flags: {variant: its train flags} in place of
    VARIANTS' (research.scaling's)."""
    runs = [(v, s, f"{root}/{v}-seed{s}", *([flags[v]] if flags else [])) for v in variants for s in seeds]
    if not train:
        runs = [r for r in runs if os.path.isfile(f"{r[2]}/summary.json")]
    with job_pool(jobs, ray_address) as map_jobs:
        missing = [v for v in variants if v not in {r[0] for r in runs}]
        if missing:        # as research.analyses: no report of runs that are not there
            fail(f"no finished runs of {', '.join(missing)} under {root} (run without --no-train)")
        outs = map_jobs(train_run, runs)
        evaluations = map_jobs(functools.partial(evaluate_run, episodes=episodes, split=split, fresh=fresh), outs)
    return dict(zip(outs, evaluations))


def variant_tables(variants, seeds, root, results, extra_row=""):
    header = "| run | " + " | ".join(c for c, _ in COLUMNS) + " |"
    lines = []
    for variant in variants:
        rows = [(s, results[f"{root}/{variant}-seed{s}"]) for s in seeds if f"{root}/{variant}-seed{s}" in results]
        lines += [f"## {VARIANTS[variant][0]}", "", header, "|" + "---|" * (len(COLUMNS) + 1)]
        for seed, r in rows:
            lines.append(f"| seed {seed} | " + " | ".join(fmt(f(r)) for _, f in COLUMNS) + " |")
        lines.append("| **mean ± 95% CI** | " + " | ".join(mean_ci([f(r) for _, r in rows]) for _, f in COLUMNS) + " |")
        lines += [extra_row, ""] if extra_row else [""]
    return lines


def provenance():
    """The "made_by" record of a results file this code writes: the commit the code was at and
    the tracked *.py files with uncommitted changes (none: the commit alone made it; commit None
    outside a git checkout), the exact command line, the machine and the UTC date."""
    def git(*args):
        proc = subprocess.run(["git", "-C", ROOT, *args], capture_output=True, text=True)
        return proc.stdout.strip() if proc.returncode == 0 else None
    return {"commit": git("rev-parse", "HEAD"), "uncommitted_py": (git("diff", "--name-only", "HEAD", "--", "*.py")
                                                                  or "").split(),
            "command": shlex.join([os.path.basename(sys.orig_argv[0]), *sys.orig_argv[1:]]),
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version(),
                        "torch": torch.__version__, "highway_env": importlib.metadata.version("highway-env")},
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def write_report(name, lines, data):
    """results/NAME.md (the lines) and results/NAME.json (data, with its "made_by" record)."""
    data = {**data, "made_by": provenance()}
    os.makedirs("results", exist_ok=True)
    atomic_write(f"results/{name}.md", lambda f: f.write("\n".join(lines) + "\n"))
    atomic_write(f"results/{name}.json", lambda f: json.dump(data, f, indent=1))
    print("\n".join(lines))


def table2(seeds, jobs, root, ray_address=None):
    """Table 2 side by side (§5.1): the paper's rows next to ours, every method over `seeds`,
    the rule-based reference policy, and Fig. 3 over the first 900 training episodes."""
    results = run_variants(TABLE2, seeds, jobs, root, ray_address=ray_address)
    rule = {k: evaluate(E.IntersectionEnv(S.configurations(), k), rule_policy, 100, 0) for k in (3, 5)}
    by_variant = {v: [results[o] for o in results if os.path.basename(o).rsplit("-seed", 1)[0] == v] for v in TABLE2}
    column = lambda v, f: mean_ci([f(r) for r in by_variant[v]])
    lines = ["# Table 2, reproduced: every method side by side", "",
             f"`python -m research.experiments table2 --seeds {' '.join(map(str, seeds))}`. Evaluation: 100 deterministic "
             "episodes drawn uniformly from the 72 configurations with seed 0, 3 learners (zero-shot: 5). Training "
             "collisions CC: the first 900 training episodes after Phase 1 (the paper's budget); `--imitate` "
             "counts its imitation episodes. Ours: mean ± 95% CI over seeds (Student t); the paper: one seed.", "",
             "| method | seeds | CC, paper | CC, ours (first 900) | eval collisions, paper | eval collisions, ours "
             "| ATT, paper | ATT, ours | eval SR | zero-shot SR (5) | training episodes, ours |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for v in TABLE2:
        paper = PAPER_TABLE2.get(v, ("–", "–", "–"))
        lines.append(f"| {TABLE2_NAMES[v]} | {len(by_variant[v])} | {paper[0]} | "
                     f"{column(v, lambda r: r['train']['first900_collisions'])} | {paper[1]} | "
                     f"{column(v, lambda r: r['k3']['collisions'])} | {paper[2]} | "
                     f"{column(v, lambda r: r['k3']['avg_travel_time'])} | {column(v, lambda r: r['k3']['success_rate'])} | "
                     f"{column(v, lambda r: r['k5']['success_rate'])} | "
                     f"{column(v, lambda r: r['train']['train_episodes'] + r['train']['phase1_episodes'])} |")
    lines += [f"| rule-based reference policy (privileged; not learned) | – | – | – | – | {rule[3]['collisions']} | – | "
              f"{rule[3]['avg_travel_time']:.2f} | {rule[3]['success_rate']:.2f} | {rule[5]['success_rate']:.2f} | – |", "",
              "Training dynamics of every method over its first 900 training episodes (Fig. 3; moving average 20, "
              "mean and 95% band over seeds): [table2_dynamics.png](figures/table2_dynamics.png)", "",
              "## Every seed", ""]
    lines += variant_tables(TABLE2, seeds, root, results)
    groups = {v: [o for o in results if os.path.basename(o).rsplit("-seed", 1)[0] == v]
              for v in TABLE2 if not v.startswith("imitate")}
    fig = plot_dynamics(groups, max_episodes=900, phase2_only=True)
    os.makedirs("results/figures", exist_ok=True)
    fig.savefig("results/figures/table2_dynamics.png", dpi=90)
    pyplot().close(fig)
    write_report("table2", lines, {"runs": results, "rule": rule})


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


DYNAMICS = [("success", "success rate"), ("collision", "collision rate"), ("reward", "cumulative episode reward R"),
            ("travel_time", "ATT of the learners that crossed [steps]")]


def plot_dynamics(groups, window=20, max_episodes=None, phase2_only=False):
    """Fig. 3 / fig:results: each metric of episodes.csv over training episodes (all, or Phase 2's only), moving
    average `window`; per group the mean over its runs and a 95% band (t interval over runs).
    groups: {label: [run folder]}. Returns the figure."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(13, 8))
    axes = axes.ravel()
    for n, (label, outs) in enumerate(groups.items()):
        rows = [[r for r in read_episodes(f"{o}/episodes.csv") if not phase2_only or r["phase"] == "phase2"][:max_episodes]
                for o in outs]
        length = min(map(len, rows))
        for ax, (key, name) in zip(axes, DYNAMICS):
            curves = np.array([moving_average([float(r[key]) for r in run[:length]], window) for run in rows])
            mean = np.nanmean(curves, 0)
            if len(curves) > 1:
                half = T_95.get(len(curves) - 1, 1.96) * np.nanstd(curves, 0, ddof=1) / np.sqrt(len(curves))
                ax.fill_between(np.arange(length), mean - half, mean + half, color=f"C{n}", alpha=0.2, lw=0)
            ax.plot(mean, color=f"C{n}", lw=1, label=f"{label} ({len(curves)} seeds)")
            ax.set(xlabel="training episode" + (" (Phase 2)" if phase2_only else ""),
                   title=f"{name}, moving average {window}")
    axes[0].set_ylim(0, 1)
    axes[1].set_ylim(0, 1)
    axes[0].legend()
    fig.tight_layout()
    return fig


def plot_learning_curves(variants, seeds, root, path):
    """Moving success rate (window 500) over training episodes: one thin line a seed, the mean thick."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 5))
    for n, variant in enumerate(variants):
        curves = [moving_average([int(r["success"]) for r in read_episodes(f"{root}/{variant}-seed{s}/episodes.csv")],
                                 500) for s in seeds if os.path.isfile(f"{root}/{variant}-seed{s}/summary.json")]
        if not curves:
            continue
        for c in curves:
            ax.plot(c, color=f"C{n}", lw=0.5, alpha=0.5)
        length = min(len(c) for c in curves)
        ax.plot(np.mean([c[:length] for c in curves], 0), color=f"C{n}", lw=2, label=variant)
    ax.set(xlabel="training episode (Phase 1 and 2)", ylabel="success rate (moving average 500)", ylim=(0, 1))
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


SUMMARY = [("eval SR", lambda r: r["k3"]["success_rate"]), ("eval collisions", lambda r: r["k3"]["collisions"]),
           ("ATT", lambda r: r["k3"]["avg_travel_time"]), ("SR, z random", lambda r: r["random"]["success_rate"]),
           ("SR, z zero", lambda r: r["zero"]["success_rate"]), ("zero-shot SR", lambda r: r["k5"]["success_rate"]),
           ("training episodes", lambda r: r["train"]["train_episodes"] + r["train"]["phase1_episodes"])]


def summary_table(variants, root, results):
    """One row per variant: the mean over its seeds (the per-seed tables follow)."""
    lines = ["| variant | flags | seeds | " + " | ".join(c for c, _ in SUMMARY) + " |", "|" + "---|" * (len(SUMMARY) + 3)]
    for variant in variants:
        runs = [r for out, r in results.items() if os.path.basename(out).rsplit("-seed", 1)[0] == variant]
        flags = " ".join(VARIANTS[variant][1]) or "(defaults)"
        cells = [fmt(np.nanmean([f(r) for r in runs])) for _, f in SUMMARY]
        lines.append(f"| {variant} | `{flags}` | {len(runs)} | " + " | ".join(cells) + " |")
    return lines


DEFAULT_ROWS = {   # variant: its row in the default study's summary (default_summary)
    "default": "the default (`python train.py`)", "default-no-master": "no Master (`--no-master`: z = 0)",
    "default-on-policy": "not played ahead (`--no-play-ahead`)",
    "default-bs2048": "the recipe's minibatch 2,048 (`--batch-size 2048`)",
    "default-10k": "the recipe's 10,000 episodes (`--episodes-per-cycle 10000`)",
    "recipe": "the studies' recipe (`--preset recipe`)"}
DEFAULT_COLUMNS = [   # (header, metric of one run's results, shown in %): the default study's summary
    ("eval SR", lambda r: r["k3"]["success_rate"], True),
    ("eval collisions / 100", lambda r: 100 * r["k3"]["collisions"] / r["k3"]["episodes"], False),
    ("SR, z zero", lambda r: r.get("zero", {}).get("success_rate", np.nan), True),
    ("SR, z random", lambda r: r.get("random", {}).get("success_rate", np.nan), True),
    ("zero-shot SR (5)", lambda r: r["k5"]["success_rate"], True),
    ("training episodes", lambda r: r["train"]["train_episodes"] + r["train"]["phase1_episodes"], False),
    ("train wall [s]", lambda r: r["train"]["wall_seconds"], False),
    ("train CPU [s]", lambda r: r["train"]["cpu_seconds"], False)]


def default_summary(variants, results):
    """The default study's summary (results/default.md, docs/default.md): one row per variant that
    has runs, mean ± 95% CI over its seeds, of the evaluation on the 72 (SR and collisions with 3
    learners, SR with z zero and random (§5.2.1) and zero-shot with 5 (§5.3)) and of the training
    (episodes, wall and CPU seconds, from each run's summary.json)."""
    groups = by_variant_and_seed(results)
    rows = [(DEFAULT_ROWS.get(v, v), ", ".join(seed for seed, _ in groups[v]), [r for _, r in groups[v]])
            for v in variants if v in groups]
    return seeds_table("variant", rows, DEFAULT_COLUMNS)


def investigate(variants, seeds, jobs, root, train=True, ray_address=None, command="investigate"):
    """The variants over seeds, a summary row each and every seed's: results/<report>.md and .json
    (REPORTS[command]: investigate's; the levers' with 200 evaluation episodes and the test split,
    whose table comes first; the default study's, whose summary (default_summary) comes first)."""
    report, title, write_up, episodes, split = REPORTS[command]
    results = run_variants(variants, seeds, jobs, root, train, ray_address, episodes, split)
    plot_learning_curves([v for v in variants if v in CURVES[command]] or variants, seeds, root,
                         f"results/{report}_curves.png")     # a few: 20 lines are unreadable
    lines = [f"# {title}: the tables", "",
             f"`python -m research.experiments {command} --variants {' '.join(variants)} --seeds "
             f"{' '.join(map(str, seeds))}{'' if train else ' --no-train'}`; evaluation as in table2.md"
             f"{'' if episodes == 100 else f', {episodes} episodes'}. Learning curves: "
             f"[{report}_curves.png]({report}_curves.png). The write-up is in {write_up}.", ""]
    if split:
        lines += [f"On the 72 ({episodes} episodes) and on each of the {len(S.load_scenarios(split))} unseen "
                  f"configurations of {os.path.relpath(split, ROOT)} once; mean ± 95% CI over the seeds.", ""]
        lines += split_summary(variants, results) + [""]
    if command == "default":
        ran = "on Ray" if ray_address is not None else f"{jobs} at a time (`--jobs {jobs}`)"
        lines += [f"On the 72: {episodes} episodes drawn with seed 0, 3 learners (zero-shot: 5); mean ± 95% CI over the "
                  f"seeds. Train wall and CPU seconds are each run's (summary.json), the runs trained {ran}.", ""]
        lines += default_summary(variants, results) + [""]
    lines += summary_table(variants, root, results) + [""]
    lines += variant_tables(variants, seeds, root, results)
    write_report(report, lines, {"runs": results, "constant": constant_policies(episodes)})


def constant_policies(episodes):
    """The §4.4 metrics of the two constant policies, every learner always decelerating or always
    accelerating, on the evaluation episodes of the 72 (drawn with seed 0, 3 learners): a run
    whose deterministic policy collapsed to one of them evaluates exactly to it, and the doc
    tables name the seeds that did (research.tables.sr_cell)."""
    env = E.IntersectionEnv(S.configurations(), 3)
    return {name: brief(evaluate(env, lambda obs, env, a=action: [a] * env.n_learners, episodes, 0))
            for name, action in (("always decelerate", E.DECELERATE), ("always accelerate", E.ACCELERATE))}


def by_variant_and_seed(runs):
    """{variant: [(seed, results)]} from a results JSON's {run folder `<variant>-seed<S>`: results}."""
    groups = {}
    for out, r in runs.items():
        variant, seed = os.path.basename(out).rsplit("-seed", 1)
        groups.setdefault(variant, []).append((seed, r))
    return groups


def by_variant(runs):
    """{variant: [the results of each seed's run]} from a results JSON's {run folder: results}."""
    return {variant: [r for _, r in pairs] for variant, pairs in by_variant_and_seed(runs).items()}


def cell(values, percent=False, ci=True):
    """A doc table cell over seeds: 'mean ± 95% CI' (only the mean if every seed agrees or ci is
    False), NaNs left out, '–' if nothing is left; percent: fractions shown as %."""
    values = np.array([100 * v if percent else v for v in values if v == v], float)
    if not len(values):
        return "–"
    text = fmt(values.mean())
    if ci and len(set(values)) > 1:            # as mean_ci, with half-widths >= 100 in full
        half = T_95.get(len(values) - 1, 1.96) * values.std(ddof=1) / np.sqrt(len(values))
        text += f" ± {half:,.0f}" if half >= 100 else f" ± {fmt(half, 2)}"
    return text + ("%" if percent else "")


def split_summary(variants, results):
    """One row per variant, mean ± 95% CI over its seeds: the columns of the generalization table
    (the 72 and the unseen split, 3 and 5 learners), then the proto-plan ablation on the 72."""
    columns = [*GENERALIZATION_COLUMNS, ("SR, z random, the 72", lambda r: r["random"]["success_rate"], True),
               ("SR, z zero, the 72", lambda r: r["zero"]["success_rate"], True),
               ("train wall [s]", lambda r: r["train"]["wall_seconds"], False)]
    groups = by_variant_and_seed(results)
    rows = [(v, ", ".join(seed for seed, _ in groups[v]), [r for _, r in groups[v]]) for v in variants if v in groups]
    return seeds_table("variant", rows, columns)


# --- how far each method generalizes (`python -m research.experiments generalization`) -------
TEST_SPLIT = "splits/test.json"   # 200 unseen configurations (`python -m tools.generator --generate 200 --seed 1000`)
GENERALIZATION = ["default", "default-no-master", "recipe", "paper", "no-master", "imitate", "imitate-no-master", "qmixwd",
                  "vn-maddpg"]   # under --root; the rows without a finished run are left out
CEILING = ["imitate-planner", "imitate-planner-no-master"]                                         # --ceiling-root
REFERENCES = {"rule": ("the rule-based reference policy (`tools.rule.rule_policy`; privileged, not learned)",
                       rule_policy),
              "planner": ("the privileged planner (`tools/planner.py`: receding-horizon search; not learned)",
                          planner.planner_policy),
              "planner-margin": ("the margin planner (`tools/planner.py` keeping planner.MARGIN between vehicles; "
                                 "privileged, not learned)", planner.margin_planner_policy)}
GENERALIZATION_NAMES = {**TABLE2_NAMES, "imitate-planner": "the ceiling: MAPS by imitation of the planner on "
                        "splits/train.json (`--imitate --teacher planner --scenarios splits/train.json`)",
                        "imitate-planner-no-master": "the ceiling with no Master (the same, `--no-master`)"}
GENERALIZATION_COLUMNS = [   # (header, metric of one run's results, shown in %)
    ("SR, the 72", lambda r: r["k3"]["success_rate"], True),
    ("collisions / 100, the 72", lambda r: 100 * r["k3"]["collisions"] / r["k3"]["episodes"], False),
    ("ATT, the 72", lambda r: r["k3"]["avg_travel_time"], False),
    ("SR, unseen", lambda r: r["split"]["k3"]["success_rate"], True),
    ("collisions / 100, unseen", lambda r: 100 * r["split"]["k3"]["collisions"] / r["split"]["k3"]["episodes"], False),
    ("ATT, unseen", lambda r: r["split"]["k3"]["avg_travel_time"], False),
    ("SR unseen − SR on the 72", lambda r: r["split"]["k3"]["success_rate"] - r["k3"]["success_rate"], True),
    ("zero-shot SR (5), the 72", lambda r: r["k5"]["success_rate"], True),
    ("zero-shot SR (5), unseen", lambda r: r["split"]["k5"]["success_rate"], True)]


def evaluate_reference(item):
    """(reference, where, k) -> the §4.4 metrics of a privileged reference policy with k learners:
    on the 72 ("72": 100 uniform draws, seed 0) or on each configuration of a split file once."""
    name, where, k = item
    scenarios = S.configurations() if where == "72" else S.load_scenarios(where)
    with torch.no_grad():
        return evaluate(E.IntersectionEnv(scenarios, k), REFERENCES[name][1], 100, 0, each=where != "72")


def reference_metrics(names, split, jobs, cache):
    """{reference: its metrics on the 72 (k3, k5) and on `split` ("split": {k3, k5})}
    (evaluate_reference) for the named REFERENCES, kept in the JSON file `cache` for the same
    split (by SHA-256) and reused from it: the planners' episodes on highway-env are the slowest
    part of a report. research.ceiling reads the same file format."""
    saved = {"split_sha256": file_digest(split), "references": {}}
    if os.path.isfile(cache):
        with open(cache) as f:
            found = json.load(f)
        if found.get("split_sha256") == saved["split_sha256"]:
            saved = found
    missing = [name for name in names if name not in saved["references"]]
    if missing:
        items = [(name, where, k) for name in missing for where in ("72", split) for k in (3, 5)]
        with job_pool(jobs) as map_jobs:
            metrics = map_jobs(evaluate_reference, items)
        for name in missing:
            saved["references"][name] = {"split": {}}
        for (name, where, k), m in zip(items, metrics):
            (saved["references"][name] if where == "72" else saved["references"][name]["split"])[f"k{k}"] = brief(m)
        os.makedirs(os.path.dirname(cache) or ".", exist_ok=True)
        atomic_write(cache, lambda f: json.dump(saved, f))
    return {name: saved["references"][name] for name in names}


def brief(metrics):
    """An evaluation's metrics without the per-episode rewards (the summary's JSON stays small)."""
    return {k: v for k, v in metrics.items() if k != "episode_rewards"}


def generalization_table(generalization):
    """One row per method, mean ± 95% CI over its seeds (named), the references once: the table of
    results/generalization.md and docs/results.md. generalization: generalization.json's content."""
    groups = by_variant_and_seed(generalization["runs"])
    rows = [(GENERALIZATION_NAMES[v], ", ".join(seed for seed, _ in groups[v]), [r for _, r in groups[v]])
            for v in GENERALIZATION + CEILING if v in groups]
    rows += [(REFERENCES[name][0], "–", [r]) for name, r in generalization["references"].items()]
    return seeds_table("method", rows, GENERALIZATION_COLUMNS)


def seeds_table(first, rows, columns):
    """A markdown table with a row per (name, seeds, results of its runs): each column's
    (header, metric of one run's results, shown in %) as cell() over the runs."""
    lines = [f"| {first} | seeds | " + " | ".join(h for h, _, _ in columns) + " |", "|---|---|" + "---:|" * len(columns)]
    for name, seeds, results in rows:
        lines.append(f"| {name} | {seeds} | " + " | ".join(cell([f(r) for r in results], percent)
                                                         for _, f, percent in columns) + " |")
    return lines


def generalization_lines(generalization, command):
    """results/generalization.md: the table, then every seed."""
    unseen = generalization["references"]["planner"]["split"]["k3"]["episodes"]
    lines = [f"# How far each method generalizes: the 72 configurations and {unseen} unseen ones", "",
             f"`{command}`. The 72: 100 deterministic episodes drawn uniformly with seed 0 (Table 2's protocol); "
             f"unseen: each of the {unseen} configurations of {generalization['split']} once (drawn in the paper's ranges, "
             "solvable by search, not solved by keep-speed, always-accelerate or fixed-yield; never trained on). "
             "3 learners; zero-shot: all 5 vehicles learn. Mean ± 95% CI over seeds (Student t).", ""]
    lines += generalization_table(generalization) + ["", "## Every seed", ""]
    header = " | ".join(h for h, _, _ in GENERALIZATION_COLUMNS)
    groups = by_variant_and_seed(generalization["runs"])
    for v in (v for v in GENERALIZATION + CEILING if v in groups):
        lines += [f"### {GENERALIZATION_NAMES[v]}", "", f"| seed | {header} |", "|---|" + "---:|" * len(GENERALIZATION_COLUMNS)]
        lines += [f"| {seed} | " + " | ".join(cell([f(r)], percent) for _, f, percent in GENERALIZATION_COLUMNS) + " |"
                  for seed, r in groups[v]] + [""]
    return lines


def generalization(root, ceiling_root, seeds, jobs=1, split=TEST_SPLIT):
    """Every method of Table 2 (the finished runs `<variant>-seed<S>` under `root`), the ceiling
    (under `ceiling_root`), the rule policy and the planner, on the 72 and on `split`, with 3 and 5
    learners: results/generalization.md and .json. Trains nothing; the runs' evaluations are
    evaluate_run's (cached in each run folder)."""
    folders = [f"{r}/{v}-seed{s}" for variants, r in ((GENERALIZATION, root), (CEILING, ceiling_root))
               for v in variants for s in seeds]
    folders = [f for f in folders if os.path.isfile(f"{f}/summary.json")]
    refs = reference_metrics(list(REFERENCES), split, jobs, f"{root}/references.json")
    with job_pool(jobs) as map_jobs:
        evaluations = map_jobs(functools.partial(evaluate_run, split=split), folders)
    runs = {f: {"k3": brief(r["k3"]), "k5": brief(r["k5"]), "split": {k: brief(m) for k, m in r["split"].items()}}
            for f, r in zip(folders, evaluations)}
    command = (f"python -m research.experiments generalization --root {root} --ceiling-root {ceiling_root} "
               f"--seeds {' '.join(map(str, seeds))}")
    data = {"split": split, "split_sha256": file_digest(split), "seeds": seeds, "runs": runs, "references": refs}
    write_report("generalization", generalization_lines(data, command), data)


# --- the committed networks (`python -m research.experiments pretrained`) ---------------------------
def timed(script, *args):
    """{"command", "output" (its stdout), "wall_seconds", "cpu_seconds" (user + system)} of
    `python SCRIPT ARGS` (SCRIPT: train.py or evaluate.py, beside research/) run to its end in the
    working directory; its one error line if it fails."""
    command = ["python", script, *args]
    before, start = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    proc = subprocess.run([sys.executable, os.path.join(ROOT, script), *args], capture_output=True, text=True)
    wall, after = time.perf_counter() - start, resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        fail(f"{shlex.join(command)} failed: " + (proc.stderr.strip().splitlines() or ["no message"])[-1])
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return {"command": shlex.join(command), "output": proc.stdout, "wall_seconds": round(wall, 1),
            "cpu_seconds": round(cpu, 1)}


def copy_networks(run, dest):
    """dest/: run's config.json and summary.json, and its checkpoint.pt reduced to what evaluate.py
    reads (config, Master, Worker: no optimizer state, so it cannot be resumed)."""
    os.makedirs(dest, exist_ok=True)
    for name in ("config.json", "summary.json"):
        shutil.copyfile(f"{run}/{name}", f"{dest}/{name}")
    state = torch.load(f"{run}/checkpoint.pt", weights_only=True)
    torch.save({key: state[key] for key in ("config", "master", "worker")}, f"{dest}/checkpoint.pt")


# The README's GIF shows an episode in which a learner yields to another (first_yield), from the env's state:
CROSSING_GAP = 2.0    # [m] two paths cross (or merge) where their lanes through the intersection come this close
SLOWDOWN = 1.0        # [m/s] a learner slows down when its speed drops by more than this over one decision (1 s)


@functools.lru_cache(maxsize=None)
def routes_cross(a, b):
    """Whether the paths of two vehicles, (approach, turn) each, meet inside the intersection: their
    lanes through it (the middle lane of env.route_for) come within CROSSING_GAP of each other,
    where they cross or where two turns join one exit lane. Two paths from one approach share their
    entry lane: there one follows the other, it does not cross it (False)."""
    if a[0] == b[0]:
        return False
    points = []
    for approach, turn in (a, b):
        lane = E.intersection_network().get_lane(E.route_for(approach, turn)[1])
        points.append(np.array([lane.position(s, 0) for s in np.linspace(0, lane.length, 60)]))
    return bool(np.linalg.norm(points[0][:, None] - points[1][None], axis=-1).min() < CROSSING_GAP)


def traced_episode(env, policy, seed):
    """(last info, each learner's (approach, turn), trajectory) of the first episode of
    `python evaluate.py --seed S` (env.reset(seed=S), as evaluate.play_episodes and the GIF's
    env.record_episode draw it), played with policy(obs, env). trajectory[t]: at decision t (0: the
    start, then after each step) each learner's {"position": (x, y) [m] in highway-env's frame, whose
    origin is the intersection's centre, "speed" [m/s], "crossed": on its exit lane or arrived}."""
    def state():
        return [{"position": tuple(float(x) for x in car.body.position), "speed": float(car.body.speed),
                 "crossed": bool(car.arrived or car.body.target_lane_index[0].startswith("il"))}
                for car in env.learners]
    obs, info = env.reset(seed=seed)
    trajectory, done = [state()], False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs, env))
        trajectory.append(state())
        done = terminated or truncated
    return info, [(car.approach, car.turn) for car in env.learners], trajectory


def first_yield(routes, trajectory):
    """(a, b, t): learner a yields to learner b from decision t (the first such t and pair), or None.
    a yields to b when over the step from decision t to t + 1 a slows down (its speed drops by more
    than SLOWDOWN: its Worker decelerated, §3.4.2, lowering its target speed) while b is nearer the
    intersection's centre than a on a path that crosses a's (routes_cross), and b then reaches its
    exit lane before a does, neither having reached it at t. routes and trajectory: as
    traced_episode returns them."""
    reached = [next((t for t, step in enumerate(trajectory) if step[i]["crossed"]), None) for i in range(len(routes))]
    for t, (now, after) in enumerate(zip(trajectory, trajectory[1:])):
        for a, b in itertools.permutations(range(len(routes)), 2):
            if (None not in (reached[a], reached[b]) and t < reached[b] < reached[a]
                    and now[a]["speed"] - after[a]["speed"] > SLOWDOWN
                    and np.hypot(*now[b]["position"]) < np.hypot(*now[a]["position"])
                    and routes_cross(routes[a], routes[b])):
                return a, b, t
    return None


def first_yielding_seed(dest, seeds=100):
    """(seed, who yields to whom) for the first evaluation seed S < seeds whose first episode
    (`python evaluate.py DEST --seed S`) the networks of dest solve with a learner yielding to
    another (first_yield): the README's GIF shows the learners coordinating, not merely crossing.
    Who yields: {"learner": a, "approach", "turn", "to": the same of b, "step": t} (a and b: indices
    of the env's learners, which in the 72 are the configuration's vehicles 0-2)."""
    cfg, policy = load_policy(dest)
    for seed in range(seeds):
        with torch.no_grad():
            info, routes, trajectory = traced_episode(make_env(cfg, S.configurations()), policy, seed)
        found = first_yield(routes, trajectory) if info["success"] else None
        if found:
            a, b, t = found
            vehicle = lambda i: {"learner": i, "approach": routes[i][0], "turn": routes[i][1]}
            return seed, {**vehicle(a), "to": vehicle(b), "step": t}
    fail(f"{dest}: in none of the first episodes of seeds 0-{seeds - 1} that the networks solve does a learner yield")


def pretrained(dest="pretrained", gif="docs/episode.gif"):
    """The committed networks: `python train.py` (the default, seed 42, into runs/seed42) copied
    into dest (copy_networks), evaluated as the README shows it (`python evaluate.py`, on
    highway-env and on the vector env, timed), and the README's GIF of one episode they solve in
    which a learner yields to another (first_yielding_seed).
    dest/made_by.json records every command with its output and times (the README renders it)."""
    record = {**provenance(), "seed": 42}
    record["train"] = timed("train.py", "--no-progress")     # prints what `python train.py` prints
    record["train"]["training_success_last_500"] = success_rate(read_episodes("runs/seed42/episodes.csv"), 500)
    copy_networks("runs/seed42", dest)
    record["evaluate"] = timed("evaluate.py", dest)
    record["evaluate_vector"] = timed("evaluate.py", dest, "--sim", "vector")
    record["metrics"] = brief(evaluate_conditions(dest, K_CONDITIONS[:1], S.configurations(), 100, 0)["k3"])
    seed, yielding = first_yielding_seed(dest)
    cfg, policy = load_policy(dest)
    with torch.no_grad():
        info = E.record_episode(make_env(cfg, S.configurations()), policy, gif, seed=seed)
    scenario = next(c for c in S.configurations() if c.name == info["scenario"])
    where = "" if os.path.abspath(dest) == os.path.abspath(os.path.join(ROOT, "pretrained")) else f"{dest} "
    record["gif"] = {"command": f"python evaluate.py {where}--gif {gif} --seed {seed}", "seed": seed,
                     "scenario": scenario.name, "background": len(scenario.vehicles) - cfg["learners"],
                     "yield": yielding}
    atomic_write(f"{dest}/made_by.json", lambda f: json.dump(record, f, indent=1))
    print(record["train"]["output"] + record["evaluate"]["output"] + f"GIF: {record['gif']['command']}")


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m research.experiments")
    sub = parser.add_subparsers(dest="command", required=True)
    seeds, jobs = dict(type=number(int, SEEDS), nargs="+"), dict(type=number(int, "[1, inf)"), default=2)
    t2 = sub.add_parser("table2", help="Table 2 side by side: every method over seeds")
    t2.add_argument("--seeds", **seeds, default=[42, 1, 2, 3, 4])
    t2.add_argument("--jobs", **jobs, help="parallel training processes")
    t2.add_argument("--root", default="runs/table2", help="where the run folders go")
    add_ray_argument(t2)
    for command, variants, about in (("investigate", INVESTIGATION, "the recipe variants over seeds (docs/investigation.md)"),
                                     ("levers", LEVERS, "the levers and their no-Master controls over seeds (docs/levers.md)"),
                                     ("default", DEFAULT_STUDY, "python train.py's default, each of its levers removed, "
                                      "its no-Master control and the recipe over seeds (docs/default.md)")):
        inv = sub.add_parser(command, help=about)
        inv.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=variants)
        inv.add_argument("--seeds", **seeds, default=STUDY_SEEDS[command])
        inv.add_argument("--jobs", **jobs, help="parallel training processes")
        inv.add_argument("--root", default=f"runs/{REPORTS[command][0]}", help="where the run folders go")
        inv.add_argument("--no-train", action="store_true", help="only evaluate and tabulate the runs that exist")
        add_ray_argument(inv)
    gen = sub.add_parser("generalization", help="every method on the 72 and on the 200 unseen configurations "
                         "of splits/test.json; trains nothing")
    gen.add_argument("--seeds", **seeds, default=[42, 1, 2, 3, 4])
    gen.add_argument("--root", default="runs/table2", help="where Table 2's run folders are (python -m research.experiments table2)")
    gen.add_argument("--ceiling-root", default="runs/ceiling",
                     help="where the ceiling's run folders are (imitate-planner[-no-master]-seed<S>; rows "
                     "without a finished run are left out)")
    gen.add_argument("--jobs", **{**jobs, "default": 1}, help="parallel evaluation processes")
    pre = sub.add_parser("pretrained", help="the committed networks: python train.py (seed 42, into runs/seed42) "
                         "copied into pretrained/ with its made_by.json, and the README's GIF")
    pre.add_argument("--dest", default="pretrained", help="where the networks go")
    pre.add_argument("--gif", default="docs/episode.gif", help="the README's GIF: one episode they solve in which a "
                     "learner yields to another")
    args = parser.parse_args(argv)
    if args.command == "table2":
        table2(args.seeds, args.jobs, args.root, args.ray)
    elif args.command == "pretrained":
        pretrained(args.dest, args.gif)
    elif args.command == "generalization":
        if not os.path.isdir(args.root):
            fail(f"--root {args.root}: no such folder (Table 2's runs: python -m research.experiments table2)")
        generalization(args.root, args.ceiling_root, args.seeds, args.jobs)
    else:
        investigate(args.variants, args.seeds, args.jobs, args.root, not args.no_train, args.ray, args.command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
