"""The scaling study: how MAPS's recipe and its no-Master control grow with the training budget.

    python -m research.scaling                                  # 10^4, 10^5, 10^6 episodes x seeds 42 43 44
                                                                # x {the 72, fresh} x {MAPS, no Master}
    python -m research.scaling --episodes 10000 --seeds 42      # one budget, one seed
    python -m research.scaling --flags "--episodes-per-update 64" --root runs/scaling-b64   # another recipe
    python -m research.scaling --episodes 10000 100000 --no-train   # tabulate the runs that have finished
    python -m research.scaling --episodes 10000 --seeds 42 --sweep  # and the batch-size sweep (SWEEP)
    python -m research.scaling --variants fixed-std no-master-entropy --train fresh --episodes 100000
                                                                # the recipe with z's noise held down
    python -m research.scaling --variants full-view --train fresh --episodes 100000
                                                                # the Workers see every vehicle and route
    python -m research.scaling --no-train --keep results/scaling.json   # new runs beside the earlier
                                                                # records, whose run folders are gone

Each run is `python -m research.train --seed S --out <root>/<variant>-<train>-<episodes>-seedS
[--flags] [--no-master] [--scenarios fresh] --cycles 1 --episodes-per-cycle N` (train.py when no
research flag is given: the same run), trained on either training set:

    72     the 72 configurations (scenarios.configurations), drawn uniformly each episode;
    fresh  a new configuration every episode (`--scenarios fresh`: tools.generator.draw from the
           episode's own stream, kept past the gap and background filters and the test split;
           NOT checked for needing coordination, so many are easier than the 72).

A finished run is not trained again and an interrupted one continues from its checkpoint
(research.experiments.run_variants and train_run: the run folder names the budget and the training
set, not --flags, so another recipe needs another --root). Each run is then evaluated
deterministically as research.experiments.evaluate_run does (cached in its evaluation.json): 100
uniform draws of the 72 (seed 0) with 3 learners and with 5 (zero-shot, §5.3), z random and zero
(§5.2.1), and each configuration of the test split once (splits/test.json: 200, never trained on)
with 3 and 5; and each configuration of the fresh set once (splits/fresh.json: 1,000 drawn as
`--scenarios fresh` draws them, from a stream no run trains on, each labelled by what it takes:
coordination, a simple behaviour, or no joint plan; `python -m tools.generator --generate 1000
--seed 2000 --all-classes --out splits/fresh.json`), with 3 learners, per label, beside the rule
policy and the planner on it (cached in <root>/fresh-references.json). The fresh set asks what
the test split cannot: how well a run fits the distribution the fresh runs train on, and whether
it solves the configurations one simple behaviour would. Beside them, per run: its training fit
(the success rate of its last 10% of training episodes, on its own training set, the policy
sampling), the Master's final log-std (updates.jsonl; none without a Master), wall and CPU
seconds (summary.json). Writes results/scaling.md (every configuration's mean and 95% CI over
the seeds, the fresh set by label, then every run), results/scaling.json and results/scaling.png
(SR against training episodes, log x: training fit, SR on the 72, the test split and the fresh
set; a line style per variant: MAPS solid, no Master dashed); `python -m research.tables` renders
the tables of docs/scaling.md from the JSON.

--sweep adds the batch-size sweep that chose the recipe (SWEEP): the prototype's
32-episode batches (recipe-32), the default (256) and three other batches, 10^4 episodes on the 72 each
(--sweep-seeds, default 42), evaluated the same way; results/scaling.json keeps them under "sweep".
"""
import json
import os
import platform
import shlex
import sys

import numpy as np

import scenarios as S
import vector_env as V
from research import experiments as X
from research import train as research_train
from train import SEEDS, Parser, atomic_write, entry_point, fail, number, read_episodes
from tools import generator, planner
from tools.rule import rule_policy

VARIANTS = {"maps": ("MAPS, the default recipe", []),      # name: (what it is, train flags)
            "no-master": ("no Master (`--no-master`: z = 0, the recipe's control)", ["--no-master"]),
            "fixed-std": ("MAPS, the Master's std fixed (`--fixed-master-std`: z's noise stays at its initial 0.2)",
                          ["--fixed-master-std"]),
            "no-master-entropy": ("MAPS, no entropy bonus on the Master (`--master-ent-coef 0`)",
                                  ["--master-ent-coef", "0"]),
            "full-view": ("MAPS, the full-view diagnostic (`--worker-sees-all --route-obs`: each Worker also reads "
                          "every vehicle's state and route)", ["--worker-sees-all", "--route-obs"]),
            "team-reward": ("MAPS, every Worker paid the Master's reward (`--worker-reward team`: Eq. 8 for all)",
                            ["--worker-reward", "team"])}
STUDY = ["maps", "no-master"]     # the variants run by default; fixed-std and no-master-entropy ask whether z's
                                  # noise bounds it, full-view whether what a Worker needs is in what it sees,
                                  # team-reward whether each Worker's own reward (Eq. 7) does
STYLES = [("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"), ((0, (5, 1, 1, 1, 1, 1)), "v"),
          ((0, (1, 1)), "P")]     # the plot's line and marker, in VARIANTS' order
TRAIN_SETS = {"72": ("the 72 configurations", []),
              "fresh": ("fresh configurations (`--scenarios fresh`: a new one every episode)",
                        ["--scenarios", research_train.FRESH])}
BUDGETS = [10_000, 100_000, 1_000_000]
# The batch-size sweep (--sweep) that chose the recipe: 10^4 episodes on the 72, each on top of the
# recipe with the prototype's 32-episode batches (--preset prototype --log-std-init -1.6)
PREVIOUS = ["--preset", "prototype", "--log-std-init", "-1.6"]
BATCH = lambda episodes, minibatch, epochs, lr: [*PREVIOUS, "--episodes-per-update", str(episodes), "--lockstep",
                                                 str(episodes), "--batch-size", str(minibatch), "--n-epochs",
                                                 str(epochs), "--learning-rate", lr]
SWEEP = {   # name: (batch, train flags)
    "recipe-32": ("32 episodes, minibatch 256, 5 epochs, lr 3e-4 (the prototype's batches)", PREVIOUS),
    "maps": ("256 episodes, minibatch 2,048, 10 epochs, lr 1e-3 (the default recipe)", []),
    "recipe-256-mb1024": ("256 episodes, minibatch 1,024, 5 epochs, lr 1e-3", BATCH(256, 1024, 5, "1e-3")),
    "recipe-128": ("128 episodes, minibatch 1,024, 5 epochs, lr 5e-4", BATCH(128, 1024, 5, "5e-4")),
    "recipe-512": ("512 episodes, minibatch 4,096, 10 epochs, lr 1e-3", BATCH(512, 4096, 10, "1e-3"))}
SWEEP_RUN = ("72", 10_000)    # the sweep's training set and budget
FIT_SHARE = 0.1             # the training fit: the success rate over the last 10% of the training episodes
# The fresh set: configurations drawn as `--scenarios fresh` draws them, from a stream no run trains on,
# each labelled with what it takes
# (`python -m tools.generator --generate 1000 --seed 2000 --all-classes --out splits/fresh.json`)
FRESH_SET = os.path.join(X.ROOT, "splits", "fresh.json")
CLASS_NAMES = {"coordination": "needs coordination", "simple": "simple", "unsolvable": "no joint plan"}  # generator.CLASSES
FRESH_REFERENCES = {   # name (research.experiments.REFERENCES): its batched policy on the vector env (evaluate.py's)
    "rule": lambda: V.row_by_row(rule_policy, V.highway_view), "planner": planner.vector_policy,
    "planner-margin": lambda: planner.vector_policy(planner.MARGIN)}


def run_name(variant, train, episodes):
    """<variant>-<train>-<episodes>: a run folder's name, less -seed<S>."""
    return f"{variant}-{train}-{episodes}"


def run_flags(variant, train, episodes, flags=()):
    """The train flags of one run: on top of the recipe (--preset recipe; a later --preset wins), --flags,
    the variant's, the training set's and the budget (one joint cycle of `episodes` Phase 2 episodes,
    as the recipe's)."""
    return [*X.R, *flags, *{**SWEEP, **VARIANTS}[variant][1], *TRAIN_SETS[train][1], "--cycles", "1",
            "--episodes-per-cycle", str(episodes)]


def training_fit(out):
    """The success rate of the last FIT_SHARE of a run's Phase 2 episodes (episodes.csv): how well
    it fits its own training distribution, sampling as it trains."""
    phase2 = [int(r["success"]) for r in read_episodes(f"{out}/episodes.csv") if r["phase"] != "phase1"]
    return float(np.mean(phase2[-max(1, round(FIT_SHARE * len(phase2))):]))


def master_log_std(out):
    """The mean log-std of the Master's Gaussian after its last update (updates.jsonl), or None
    when the Master never learned (--no-master)."""
    last = None
    with open(f"{out}/updates.jsonl") as f:
        for line in f:
            last = json.loads(line).get("master/log_std", last)
    return last


def run_record(out, variant, train, episodes, seed, evaluation):
    """What results/scaling.json keeps of one run: its settings, its evaluations (without the
    per-episode rewards; the fresh set's when it was evaluated on it) and its training figures."""
    summary = evaluation["train"]
    return {"variant": variant, "train": train, "episodes": episodes, "seed": seed,
            **{k: X.brief(evaluation[k]) for k in ("k3", "k5", "random", "zero")},
            "split": {k: X.brief(m) for k, m in evaluation["split"].items()},
            **({"fresh": evaluation["fresh"]} if "fresh" in evaluation else {}),
            "training": {"fit": training_fit(out), "master_log_std": master_log_std(out),
                         "wall_seconds": summary["wall_seconds"], "cpu_seconds": summary.get("cpu_seconds"),
                         "episodes_per_second": summary["train_episodes"] / summary["wall_seconds"],
                         "sim_seconds": summary.get("sim_seconds"), "learn_seconds": summary.get("learn_seconds"),
                         "last100_success_rate": summary["last100_success_rate"],
                         "train_episodes": summary["train_episodes"], "train_collisions": summary["train_collisions"]}}


def pooled(by_class, classes=generator.CLASSES):
    """The success rate over the configurations of `classes` of an evaluation per class (the fresh
    set's: evaluate_classes); NaN when none is there."""
    found = [by_class[c] for c in classes if c in by_class]
    episodes = sum(m["episodes"] for m in found)
    return sum(m["success_rate"] * m["episodes"] for m in found) / episodes if episodes else np.nan


COLUMNS = [   # (header, metric of one run's record, shown in %): the tables of results/scaling.md and docs/scaling.md
    ("training fit (last 10%)", lambda r: r["training"]["fit"], True),
    ("SR, the 72", lambda r: r["k3"]["success_rate"], True),
    ("SR, test split", lambda r: r["split"]["k3"]["success_rate"], True),
    ("zero-shot SR (5), the 72", lambda r: r["k5"]["success_rate"], True),
    ("zero-shot SR (5), test split", lambda r: r["split"]["k5"]["success_rate"], True),
    ("SR, fresh set", lambda r: pooled(r["fresh"]), True),
    ("collisions / 100, the 72", lambda r: 100 * r["k3"]["collisions"] / r["k3"]["episodes"], False),
    ("SR, z zero, the 72", lambda r: r["zero"]["success_rate"], True),
    ("Master log-std", lambda r: np.nan if r["training"]["master_log_std"] is None else r["training"]["master_log_std"],
     False),
    ("wall [s]", lambda r: r["training"]["wall_seconds"], False),
    ("CPU [s]", lambda r: np.nan if r["training"]["cpu_seconds"] is None else r["training"]["cpu_seconds"], False),
    ("episodes / s", lambda r: r["training"]["episodes_per_second"], False),
    ("playing share", lambda r: playing_share(r["training"]), True)]


def playing_share(training):
    """The share of a run's training wall time spent playing episodes (the rest: the PPO updates),
    from its summary.json's sim_seconds and learn_seconds; NaN for a record without them."""
    sim, learn = training.get("sim_seconds"), training.get("learn_seconds")
    return np.nan if sim is None or learn is None else sim / (sim + learn)


def groups(runs, variants=None):
    """[((variant, train, episodes), [records by seed])] of results/scaling.json's runs (or the
    sweep's), in the order of `variants` (default VARIANTS, then SWEEP's others)."""
    found = {}
    for r in runs.values():
        found.setdefault((r["variant"], r["train"], r["episodes"]), []).append(r)
    names = list(variants or {**VARIANTS, **SWEEP})
    order = lambda key: (names.index(key[0]), list(TRAIN_SETS).index(key[1]), key[2])
    return [(key, sorted(found[key], key=lambda r: r["seed"])) for key in sorted(found, key=order)]


def scaling_table(data):
    """One row per (variant, training set, budget): mean ± 95% CI over its seeds (research.experiments.cell)."""
    rows = [(f"{VARIANTS[v][0].split(' (')[0]}, {t}, {episodes:,}", ", ".join(str(r["seed"]) for r in records), records)
            for (v, t, episodes), records in groups(data["runs"])]
    return X.seeds_table("variant, training set, episodes", rows, COLUMNS)


def fresh_references(path, cache, names=("rule", "planner")):
    """{reference: {class: metrics}} of the named FRESH_REFERENCES (default the rule policy and
    the planner) on the fresh set `path` (evaluate_classes), kept in the JSON file `cache` and
    reused from it for the same file content (by SHA-256)."""
    digest, saved = X.file_digest(path), {}
    if os.path.isfile(cache):
        with open(cache) as f:
            found = json.load(f)
        saved = found["references"] if found.get("sha256") == digest else {}
    missing = [name for name in names if name not in saved]
    for name in missing:
        saved[name] = X.evaluate_classes({}, X.REFERENCES[name][1], path, FRESH_REFERENCES[name]())
    if missing:
        os.makedirs(os.path.dirname(cache) or ".", exist_ok=True)
        atomic_write(cache, lambda f: json.dump({"sha256": digest, "references": saved}, f))
    return {name: saved[name] for name in names}


def fresh_lines(data):
    """docs/scaling.md: the success rate on the fresh set, over all of it and per class, per
    (variant, training set, budget) over its seeds, then the rule policy's and the planner's."""
    fresh = data.get("fresh")
    if not fresh:
        return ["(No fresh set in these results: they predate it.)"]
    counts = fresh["classes"]
    columns = [(f"SR, all {fresh['configurations']:,}", lambda r: pooled(r), True),
               *[(f"SR, {CLASS_NAMES[c]} ({counts[c]:,})", lambda r, c=c: pooled(r, [c]), True) for c in generator.CLASSES],
               ("collisions / 100, all", lambda r: 100 * sum(m["collisions"] for m in r.values())
                / sum(m["episodes"] for m in r.values()), False)]
    rows = [(f"{VARIANTS[v][0].split(' (')[0]}, {t}, {episodes:,}", ", ".join(str(r["seed"]) for r in records),
             [r["fresh"] for r in records]) for (v, t, episodes), records in groups(data["runs"])]
    rows += [(X.REFERENCES[name][0], "–", [by_class]) for name, by_class in fresh["references"].items()]
    return [f"{fresh['path']}: {fresh['configurations']:,} configurations drawn as `--scenarios fresh` draws them (the "
            "gap and background filters only), from a stream no run trains on, each played once, deterministic, 3 "
            "learners; each labelled by what it takes (`python -m tools.generator --all-classes`): "
            f"{counts['coordination']:,} need coordination, {counts['simple']:,} are solved by a simple behaviour "
            f"(every learner the same plan or reaction) and {counts['unsolvable']:,} by no joint plan.", "",
            *X.seeds_table("variant, training set, episodes", rows, columns)]


def sweep_lines(data):
    """The batch-size sweep's table (docs/scaling.md), one row per batch over its seeds."""
    if "sweep" not in data:
        return ["(No sweep in these results: `python -m research.scaling --sweep`.)"]
    rows = [(f"{name}: {SWEEP[name][0]}", ", ".join(str(r["seed"]) for r in records), records)
            for (name, _, _), records in groups(data["sweep"]["runs"], SWEEP)]
    return [f"The recipe with each batch: {SWEEP_RUN[1]:,} episodes on the 72, the evaluation as above.", "",
            *X.seeds_table("PPO batch (episodes per update, minibatch, epochs, learning rate)", rows, COLUMNS)]


def runs_table(runs):
    """One row per run."""
    lines = ["| run | " + " | ".join(h for h, _, _ in COLUMNS) + " |", "|---|" + "---:|" * len(COLUMNS)]
    for out, r in runs.items():
        lines.append(f"| {os.path.basename(out)}{' (kept)' * ('made_by' in r)} | "
                     + " | ".join(X.cell([f(r)], percent) for _, f, percent in COLUMNS)
                     + " |")
    return lines


def plot(data, path):
    """SR against training episodes (log x), a panel per training set: the training fit, SR on the
    72, on the test split and on the fresh set (colours), a line and marker per variant (STYLES:
    MAPS solid with circles, no Master dashed with squares); the mean over seeds, each seed a small
    mark."""
    plt = X.pyplot()
    measures = [("training fit (its own configurations, sampling)", lambda r: r["training"]["fit"]),
                ("SR on the 72", lambda r: r["k3"]["success_rate"]),
                ("SR on the test split", lambda r: r["split"]["k3"]["success_rate"]),
                ("SR on the fresh set", lambda r: pooled(r["fresh"]))]
    fig, axes = plt.subplots(1, len(TRAIN_SETS), figsize=(11, 5.5), sharey=True)
    found = groups(data["runs"])
    for ax, (train, (title, _)) in zip(axes, TRAIN_SETS.items()):
        for v, (style, marker) in zip(VARIANTS, STYLES):
            points = [(episodes, records) for (variant, t, episodes), records in found if (variant, t) == (v, train)]
            for n, (_, f) in enumerate(measures):
                if points:
                    ax.plot([e for e, _ in points], [np.mean([f(r) for r in records]) for _, records in points],
                            ls=style, color=f"C{n}", marker=marker)
                for e, records in points:
                    ax.scatter([e] * len(records), [f(r) for r in records], color=f"C{n}", marker=marker, s=8,
                               alpha=0.4)
        ax.set(xscale="log", xlabel="training episodes", title=f"trained on {title.split(' (')[0]}", ylim=(-0.02, 1.02))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate (mean over seeds; small marks: each seed)")
    handles = [plt.Line2D([], [], color=f"C{n}", label=label) for n, (label, _) in enumerate(measures)]
    present = {variant for (variant, _, _), _ in found}
    handles += [plt.Line2D([], [], color="k", ls=style, marker=marker, label=VARIANTS[v][0].split(" (")[0])
                for v, (style, marker) in zip(VARIANTS, STYLES) if v in present]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 3), fontsize=8)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    fig.savefig(path, dpi=90)
    plt.close(fig)


def coverage(data):
    """Which budgets and seeds the results hold, and, for each of the study's BUDGETS that has no
    run, how long one run would take at the measured rate: the mean episodes per wall and per CPU
    second of the runs there are."""
    found = groups(data["runs"])
    lines = ["Runs in these results: " + "; ".join(
        f"{VARIANTS[v][0].split(' (')[0]} on {TRAIN_SETS[t][0].split(' (')[0]}, {episodes:,} episodes, "
        f"seed{'s' * (len(records) > 1)} "
        + ", ".join(str(r["seed"]) for r in records) for (v, t, episodes), records in found) + "."]
    kept = {}
    for section in (data["runs"], data.get("sweep", {}).get("runs", {})):
        for r in section.values():
            if "made_by" in r:
                m = r["made_by"]
                kept.setdefault((m["command"], m["date"][:10], (m["commit"] or "(none)")[:8]), []).append(r)
    if kept:
        lines += ["", "Kept from an earlier results file (`--keep`; their run folders were not there to evaluate "
                  "again): " + "; ".join(f"{len(records)} run{'s' * (len(records) > 1)} measured by `{command}` on {date} at commit {commit}"
                                         for (command, date, commit), records in kept.items()) + "."]
    missing = [b for b in BUDGETS if b not in {episodes for (_, _, episodes), _ in found}]
    training = [r["training"] for _, records in found for r in records]
    if missing and training:
        per_wall = np.mean([t["episodes_per_second"] for t in training])
        per_cpu = [t["train_episodes"] / t["cpu_seconds"] for t in training if t["cpu_seconds"]]
        cpu = lambda b: f" ({b / np.mean(per_cpu) / 3600:.1f} h of CPU)" if per_cpu else ""
        shares = [share for share in map(playing_share, training) if not np.isnan(share)]
        split = (f" ({100 * np.mean(shares):.0f}% of it playing episodes, the rest the PPO updates, by the runs' "
                 "wall times)") if shares else ""
        lines += ["", "Not run: " + ", ".join(f"{b:,}" for b in missing) + " episodes. At the mean rate of the runs "
                  f"above ({per_wall:.1f} episodes per wall second"
                  + (f", {np.mean(per_cpu):.1f} per CPU second" if per_cpu else "") + ", one process each) one run "
                  "of " + ", ".join(f"{b:,} episodes would take about {b / per_wall / 3600:.1f} h of wall time{cpu(b)}"
                                    for b in missing) + f"{split}, plus its evaluation."]
    return lines


def cost_lines(data, budget=BUDGETS[-1]):
    """docs/speed.md: what training costs at each measured budget, and what `budget` episodes would
    cost at that rate: per (variant, training set, budget), the mean over seeds of the episodes per
    CPU second and of the playing share, and the CPU hours of one run of `budget` episodes, all of
    it and its PPO updates alone (the CPU split as the wall time was)."""
    lines = [f"| variant, training set, episodes | seeds | episodes / CPU s | playing share | CPU for {budget:,} "
             "episodes at this rate [h] | of it the PPO updates [h] |", "|---|---|---:|---:|---:|---:|"]
    for (v, t, episodes), records in groups(data["runs"]):
        rate = np.mean([r["training"]["train_episodes"] / r["training"]["cpu_seconds"] for r in records])
        share = np.mean([playing_share(r["training"]) for r in records])
        hours = budget / rate / 3600
        lines.append(f"| {VARIANTS[v][0].split(' (')[0]}, {t}, {episodes:,} | {', '.join(str(r['seed']) for r in records)}"
                     f" | {rate:.0f} | {X.cell([share], True)} | {hours:.1f} | {X.cell([hours * (1 - share)])} |")
    return lines


def scaling_lines(data):
    """The table of docs/scaling.md and results/scaling.md: the command, every configuration over
    its seeds, what the results hold and what the missing budgets would take."""
    return [f"`{data['command']}` ({data['machine']}; training flags on top of the recipe: "
            f"`{' '.join(data['flags']) or '(none)'}`).", "", *scaling_table(data), "", *coverage(data)]


def report_lines(data):
    """results/scaling.md."""
    split = data["split"]
    return ["# The scaling study: the recipe and its no-Master control over training budgets", "",
            f"Evaluation: {data['eval_episodes']} deterministic episodes drawn uniformly from the 72 with seed 0, "
            f"and each of the {split['configurations']} configurations of {split['path']} once; 3 learners, zero-shot "
            "5. Training fit: the success rate of the last 10% of the training episodes, on the run's own training "
            "set (fresh: configurations not checked for needing coordination), the policy sampling. Mean ± 95% CI "
            "over seeds (Student t). Plot: [scaling.png](scaling.png).", "", *scaling_lines(data), "",
            "## On the fresh set, by what each configuration takes", "", *fresh_lines(data), "",
            "## The batch-size sweep", "", *sweep_lines(data), "", "## Every run", "", *runs_table(data["runs"]),
            *(["", "### The sweep's", "", *runs_table(data["sweep"]["runs"])] if "sweep" in data else [])]


def relative(path):
    """A scenario file's path as the report names it: relative to the project, if it is in it."""
    return os.path.relpath(path, X.ROOT) if path.startswith(X.ROOT) else path


def kept_records(path, split, fresh, eval_episodes, flags):
    """{section ("runs", "sweep"): {run folder: record}} of an earlier results/scaling.json, for a
    study whose run folders are gone: each record with what made it ("made_by": its own if it has
    one, else the file's). One error line when the file is missing, or was evaluated on another
    split or fresh set (their SHA-256s) or number of evaluation episodes, or trained with other
    --flags."""
    try:
        with open(path) as f:
            earlier = json.load(f)
    except OSError as e:
        fail(f"--keep: cannot read {path}: {e.strerror}")
    except ValueError:
        fail(f"--keep: {path} is not JSON")
    fields = {"split", "fresh", "runs", "made_by", "eval_episodes", "flags"}
    if not isinstance(earlier, dict) or not fields <= set(earlier) or not all(
            isinstance(earlier[k], dict) and "sha256" in earlier[k] for k in ("split", "fresh")):
        fail(f"--keep: {path} is not a results file of this study (results/scaling.json)")
    for name, digest, current in (("split", earlier["split"]["sha256"], split),
                                  ("fresh set", earlier["fresh"]["sha256"], fresh)):
        if digest != X.file_digest(current):
            fail(f"--keep: {path} was evaluated on another {name} than {relative(current)}")
    if earlier["eval_episodes"] != eval_episodes:
        fail(f"--keep: {path} was evaluated on {earlier['eval_episodes']} episodes of the 72, not {eval_episodes}")
    if earlier["flags"] != list(flags):
        fail(f"--keep: {path} was trained with --flags \"{shlex.join(earlier['flags'])}\", not \"{shlex.join(flags)}\"")
    stamp = lambda runs: {out: {**r, "made_by": r.get("made_by", earlier["made_by"])} for out, r in runs.items()}
    return {"runs": stamp(earlier["runs"]), "sweep": stamp(earlier.get("sweep", {}).get("runs", {}))}


def finished(names, seeds, root):
    """The run names of `names` ({name: key}) with a finished run under root for one of `seeds`."""
    return {n: key for n, key in names.items() if any(os.path.isfile(f"{root}/{n}-seed{s}/summary.json")
                                                        for s in seeds)}


def scaling(variants, train_sets, budgets, seeds, jobs, root, train=True, eval_episodes=100,
            split=research_train.TEST_SPLIT, flags=(), command="python -m research.scaling", sweep_seeds=(),
            fresh=FRESH_SET, keep=None):
    """Train (unless train=False) and evaluate every (variant, training set, budget, seed) with
    research.experiments.run_variants (on `split` and on the fresh set `fresh` too), and with
    sweep_seeds the batch-size sweep (SWEEP at SWEEP_RUN, those seeds); the rule policy and the
    planner on the fresh set (fresh_references, cached under root); write results/scaling.md,
    .json and .png. keep: an earlier results/scaling.json whose records stand in for the asked-for
    runs that have no run folder under root (kept_records), each saying what made it."""
    study = {run_name(v, t, e): (v, t, e) for v in variants for t in train_sets for e in budgets}
    sweep = {run_name(v, *SWEEP_RUN): (v, *SWEEP_RUN) for v in SWEEP} if sweep_seeds else {}
    kept = kept_records(keep, split, fresh, eval_episodes, flags) if keep else {"runs": {}, "sweep": {}}
    sections = {}
    for section, names, section_seeds in (("runs", study, seeds), ("sweep", sweep, sweep_seeds)):
        records, present = {}, finished(names, section_seeds, root) if not train else names
        if present:
            results = X.run_variants(list(present), section_seeds, jobs, root, train, None, eval_episodes, split,
                                     flags={n: run_flags(*key, flags) for n, key in present.items()}, fresh=fresh)
            records = {out: run_record(out, *names[os.path.basename(out).rsplit("-seed", 1)[0]],
                                       int(out.rsplit("-seed", 1)[1]), evaluation) for out, evaluation in results.items()}
        key = lambda r: (r["variant"], r["train"], r["episodes"], r["seed"])
        here = {key(r) for r in records.values()}
        for out, r in kept[section].items():      # asked for, and not evaluated from a run folder here
            if run_name(*key(r)[:3]) in names and r["seed"] in section_seeds and key(r) not in here:
                records[out] = r
        if records:
            order = lambda item: (list(names).index(run_name(*(item[1][k] for k in ("variant", "train", "episodes")))),
                                  item[1]["seed"])
            sections[section] = dict(sorted(records.items(), key=order))
    if not sections:
        fail(f"no finished runs under {root} (run without --no-train)" + (f", and none in {keep}" if keep else ""))
    data = {"command": command, "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python "
            f"{platform.python_version()}", "flags": list(flags), "eval_episodes": eval_episodes,
            "split": {"path": relative(split),
                      "sha256": X.file_digest(split), "configurations": len(S.load_scenarios(split))},
            "fresh": {"path": relative(fresh), "sha256": X.file_digest(fresh), "configurations": len(S.load_scenarios(fresh)),
                      "classes": {c: len(group) for c, group in generator.by_class(fresh).items()},
                      "references": fresh_references(fresh, f"{root}/fresh-references.json")},
            "runs": sections.get("runs", {}), **({"sweep": {"runs": sections["sweep"]}} if "sweep" in sections else {})}
    X.write_report("scaling", report_lines(data), data)
    plot(data, "results/scaling.png")
    return data


def add_evaluation_arguments(parser):
    """--no-train, --eval-episodes, --split and --fresh-set: how a study's runs are evaluated
    (research.ceiling's too)."""
    parser.add_argument("--no-train", action="store_true", help="only evaluate and tabulate the runs that exist")
    parser.add_argument("--eval-episodes", type=number(int, "[1, inf)"), default=100,
                        help="evaluation episodes on the 72 (seed 0)")
    parser.add_argument("--split", default=research_train.TEST_SPLIT,
                        help="the unseen configurations evaluated on, each once (default splits/test.json)")
    parser.add_argument("--fresh-set", default=FRESH_SET, help="configurations like those --scenarios fresh trains on, "
                        "labelled by what each takes (python -m tools.generator --all-classes), evaluated each "
                        "once (default splits/fresh.json)")


def check_split(path, flag="--split", labelled=False):
    """--split (or another flag's scenario file): a scenario file (labelled: written with
    --all-classes), or one error line before any run starts."""
    try:
        generator.by_class(path) if labelled else S.load_scenarios(path)
    except S.ScenarioError as e:
        fail(f"{flag}: {e}")


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m research.scaling")
    parser.add_argument("--episodes", type=number(int, "[1, inf)"), nargs="+", default=BUDGETS,
                        help="training budgets, Phase 2 episodes (default: 10^4 10^5 10^6)")
    parser.add_argument("--seeds", type=number(int, SEEDS), nargs="+", default=[42, 43, 44])
    parser.add_argument("--train", nargs="+", choices=list(TRAIN_SETS), default=list(TRAIN_SETS),
                        help="training sets: 72 (the 72 configurations) and fresh (--scenarios fresh: a new "
                        "configuration every episode, past the gap and background filters and the test split, not "
                        "checked for needing coordination)")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=STUDY,
                        help="maps (the recipe) and no-master (its --no-master control), the default; "
                        "fixed-std (--fixed-master-std) and no-master-entropy (--master-ent-coef 0): the recipe with "
                        "the Master's exploration noise held down; full-view (--worker-sees-all --route-obs): each "
                        "Worker also sees every vehicle's state and route (a diagnostic, not the paper's); "
                        "team-reward (--worker-reward team): every Worker paid the Master's reward")
    parser.add_argument("--flags", default="", help="train flags on top of the recipe for every run, "
                        "quoted (e.g. \"--episodes-per-update 64\"; one flag alone: --flags=--no-obs-norm); the "
                        "run folders do not name them: give another --root")
    parser.add_argument("--jobs", type=number(int, "[1, inf)"), default=2,
                        help="parallel processes (the training runs, then the evaluations)")
    parser.add_argument("--root", default="runs/scaling", help="where the run folders go")
    add_evaluation_arguments(parser)
    parser.add_argument("--sweep", action="store_true", help="also the batch-size sweep that chose the default "
                        f"recipe: {', '.join(SWEEP)} ({SWEEP_RUN[1]:,} episodes on the 72, --sweep-seeds)")
    parser.add_argument("--sweep-seeds", type=number(int, SEEDS), nargs="+", default=[42])
    parser.add_argument("--keep", metavar="JSON", help="with --no-train: an earlier results/scaling.json whose records "
                        "stand in for the runs asked for that have no run folder under --root (each keeps the record "
                        "of what made it), so a study can grow on a machine without its earlier run folders")
    args = parser.parse_args(argv)
    if args.keep and not args.no_train:
        fail("--keep tabulates earlier records beside the runs there are: give --no-train too (train new runs first)")
    check_split(args.split)
    check_split(args.fresh_set, "--fresh-set", labelled=True)
    flags = shlex.split(args.flags)
    for v in args.variants:          # a bad --flags: one line before any run starts
        for t in args.train:
            research_train.parse_args([*run_flags(v, t, args.episodes[0], flags), "--out", os.devnull])
    command = " ".join(["python -m research.scaling", *map(shlex.quote, sys.argv[1:] if argv is None else argv)])
    scaling(args.variants, args.train, args.episodes, args.seeds, args.jobs, args.root, not args.no_train,
            args.eval_episodes, os.path.abspath(args.split), flags, command, args.sweep_seeds if args.sweep else (),
            os.path.abspath(args.fresh_set), args.keep)
    return 0


if __name__ == "__main__":
    sys.exit(main())
