"""The doc tables: every table of README.md and docs/ whose numbers come from results/*.json, and
the README's text about the committed networks (pretrained/made_by.json).

    python -m research.tables            # render them into README.md and docs/ (after new results)
    python -m research.tables --check    # write nothing; exit 1 if a committed table is stale

Each table is written between `<!-- NAME:start -->` and `<!-- NAME:end -->` in the file of
DOC_TABLES; tests/test_docs.py fails when a committed table differs from its rendering.
"""
import collections
import json
import os
import re
import sys

import numpy as np

from train import Parser, entry_point
from research.experiments import (DEFAULT_STUDY, PAPER_TABLE2, TABLE2, TABLE2_NAMES, VARIANTS, by_variant,
                                  by_variant_and_seed, cell, default_summary, fmt, generalization_table, split_summary)
from research.capacity import capacity_lines
from research.ceiling import RUNS as CEILING_RUNS, ceiling_lines
from research.failures import summary_lines as failures_lines
from research.set_study import goal_lines as set_goal_lines, summary_lines as set_lines
from research.scaling import (VARIANTS as SCALING_VARIANTS, cost_lines, fresh_lines, groups as scaling_groups,
                              scaling_lines, sweep_lines)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))     # README.md, docs/ and results/

# A results JSON says what made it ("made_by": this code's record of the command, commit, machine and
# date, or a sentence for results an earlier version of the code measured); that is said under every
# table drawn from it, and in a `made-by` block of its results/NAME.md.
NOTES = ["status", "table2-intro", "table2-training", "table2-att", "table2-zero-shot", "table2-imitation"]   # from table2.json: README's status, docs/results.md
CAPACITY = ["capacity", "capacity-more-data", "capacity-16k"]   # the capacity checks' results (docs/ceiling.md)
PRETRAINED_BLOCKS = ["evaluate", "evaluate-note", "train", "train-note", "gif"]   # from pretrained/made_by.json
DOC_TABLES = {"table2": "README.md", "ablations": "docs/investigation.md", "variants": "docs/investigation.md",
              "analyses": "docs/analyses.md", "training-speed": "docs/speed.md", "rule": "docs/scenarios.md",
              "generalization": "docs/results.md", "planner": "docs/scenarios.md", "levers": "docs/levers.md",
              "scaling": "docs/scaling.md", "scaling-sweep": "docs/scaling.md", "scaling-cost": "docs/speed.md",
              "scaling-fresh": "docs/scaling.md", "targets": "docs/results.md",
              "ceiling": "docs/ceiling.md", **{name: "docs/ceiling.md" for name in CAPACITY}, "failures": "docs/failures.md",
              "default": "docs/default.md", "set-master": "docs/set_master.md", "set-master-goals": "docs/set_master.md",
              **{name: "README.md" for name in PRETRAINED_BLOCKS}, **{name: "docs/results.md" for name in NOTES[1:]}, "status": "README.md"}
SOURCES = {"table2": ["table2", "generalization"], "ablations": ["investigation", "analyses"], "variants": ["investigation", "table2"],
           "analyses": ["analyses", "table2"], "training-speed": ["table2"], "rule": ["table2"],
           "generalization": ["generalization"], "planner": ["generalization"], "levers": ["levers"],
           "scaling": ["scaling"], "scaling-sweep": ["scaling"], "scaling-cost": ["scaling"], "ceiling": ["ceiling"],
           "scaling-fresh": ["scaling"], "targets": ["table2", "generalization", "scaling", "ceiling"],
           **{name: [name] for name in CAPACITY}, "failures": ["failures"], "default": ["default"],
           "set-master": ["set_master"], "set-master-goals": ["set_master"],
           "table2-intro": ["table2"]}   # their JSONs (the intro's line speaks for every note)
# results that may not be measured yet: the command that writes them (their table says so until they are)
OPTIONAL = {"default": "python -m research.experiments default", "set_master": "python -m research.set_study"}
PAPER_SR = {"default": 100, "recipe": 100, "paper": 100, "qmixwd": 69, "vn-maddpg": 65}   # §5.1 "Safety Performance"
PAPER_ZERO_SHOT = 94                                                         # §5.3, MAPS
MAPS = ("default", "recipe", "paper")                                        # the rows of MAPS, for its paper numbers
HEADLINE = [   # (variant, name, note on its training episodes); the rows of the README's table
    ("default", "**MAPS, the default** (`python train.py`)", ""),
    ("default-no-master", "no Master: the default's Workers with z = 0 (`--no-master`)", ""),
    ("recipe", "MAPS, the studies' recipe (`--preset recipe`)", ""),
    ("paper", "MAPS, the paper's configuration (`--preset paper`)", " (Phase 1's 900, then 900)"),
    ("no-master", "no Master: the recipe's Workers with z = 0 (`--no-master`)", ""),
    ("qmixwd", "QMIXwD (`python -m baselines.qmixwd`)", " (+100 demonstration episodes)"),
    ("vn-maddpg", "VN-MADDPG (`python -m baselines.vn_maddpg`)", ""),
    ("imitate", "MAPS by imitation of the rule policy (`python -m research.train --imitate`; not the paper's "
     "method)", ""),
    ("imitate-no-master", "imitation with no Master (`--imitate --no-master`)", "")]
ABLATIONS = [  # (label, flags on top of `--preset recipe`, variant of investigation.json)
    ("**none: the recipe**", "–", "recipe"),
    ("proto-plan std 1 (SB3's `log_std_init = 0`)", "`--log-std-init 0`", "recipe-std1"),
    ("no normalization of observations and returns", "`--no-obs-norm --no-reward-norm`", "recipe-no-norm"),
    ("the paper's PPO settings: lr 0.005, an update every 2 episodes, 10 epochs, minibatch 32",
     "`--learning-rate 0.005 --episodes-per-update 2 --n-epochs 10 --batch-size 32`", "recipe-paper-ppo"),
    ("the prototype's PPO batches: an update every 32 episodes, 5 epochs, minibatch 256, lr 3e-4",
     "`--episodes-per-update 32 --lockstep 32 --n-epochs 5 --batch-size 256 --learning-rate 3e-4`", "recipe-32"),
    ("no entropy bonus (SB3's `ent_coef = 0`)", "`--ent-coef 0`", "recipe-ent0"),
    ("the paper's protocol: Phase 1, then Algorithm 1's alternation (3 cycles × 3,333)",
     "`--phase1 --schedule alternate --cycles 3 --episodes-per-cycle 3333`", "recipe-alg1"),
    ("the paper's budget: 900 episodes", "`--episodes-per-cycle 900`", "recipe-900"),
    ("2,000 episodes", "`--episodes-per-cycle 2000`", "recipe-2000"),
    ("5,000 episodes (the `d4` runs of the analyses; 400 evaluation episodes)", "`--episodes-per-cycle 5000`", "d4"),
    ("no Master: the control (z = 0 in training and evaluation)", "`--no-master`", "no-master")]
OTHER_VARIANTS = [  # (label, flags, variant, results file)
    ("paper (Table 2)", "`--preset paper`", "paper", "table2"),
    ("paper-long", "`--preset paper --episodes-per-cycle 3000`", "paper-long", "investigation"),
    ("paper-low-std", "`--preset paper --log-std-init -1.6`", "paper-low-std", "investigation"),
    ("prototype (std 1 and its 32-episode batches)", "`--preset prototype`", "prototype", "investigation"),
    ("recipe-squash", "`--squash` (z = tanh(u))", "recipe-squash", "investigation"),
    ("recipe-std0.1", "`--log-std-init -2.3`", "recipe-std0.1", "investigation"),
    ("recipe-master-ent0", "`--master-ent-coef 0`", "recipe-master-ent0", "investigation"),
    ("recipe-team-reward", "`--worker-reward team`", "recipe-team-reward", "investigation"),
    ("imitate-then-rl", "`--init-from` the `--imitate` run (+600 imitation episodes), `--log-std-init 0 "
     "--no-obs-norm`, 3,000 episodes", "imitate-then-rl", "investigation"),
    ("imitate-then-rl-low-std", "the same at the recipe's std 0.2 (`--no-obs-norm`)", "imitate-then-rl-low-std",
     "investigation"),
    ("(`--imitate`, Table 2)", "DAgger on the rule policy, no RL", "imitate", "table2")]


def regenerated(data):
    """Whether a results JSON was written by this code (its "made_by" a record, not a sentence)."""
    return not isinstance(data.get("made_by"), str)


def with_paper(text, paper):
    return text if paper is None else f"{text} ({paper})"


def headline_table(table2, generalization):
    """The README's table: every method of Table 2 on the 72 configurations, the paper's number
    in parentheses, and on the unseen configurations of the test split (where generalization.json
    evaluated these runs: both files written by this code, or both by an earlier version); the
    references last. A method with no runs in table2.json yet (the default until Table 2 is trained
    again) has no row, as in the other tables of Table 2's methods."""
    groups, rule = by_variant(table2["runs"]), table2["rule"]
    unseen, references = by_variant(generalization["runs"]), generalization["references"]
    if regenerated(table2) != regenerated(generalization):    # not the same runs: no unseen column yet
        unseen, references = {}, {n: {**r, "split": {"k3": {"success_rate": float("nan")}}} for n, r in references.items()}
    lines = ["| method | seeds | SR on the 72 (paper) | SR on unseen configurations | evaluation collisions / 100 "
             "(paper) | ATT [steps] (paper) | CC, first 900 training episodes (paper) | zero-shot SR, 5 learners "
             "(paper) | training episodes |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for variant, name, note in (row for row in HEADLINE if row[0] in groups):
        runs = groups[variant]
        cc, collisions, att = PAPER_TABLE2.get(variant, (None, None, None))
        sr = f"{PAPER_SR[variant]}%" if variant in PAPER_SR else None
        zero_shot = f"{PAPER_ZERO_SHOT}%" if variant in MAPS else None
        lines.append(" | ".join([
            f"| {name}", str(len(runs)), with_paper(cell([r["k3"]["success_rate"] for r in runs], True), sr),
            cell([r["split"]["k3"]["success_rate"] for r in unseen.get(variant, [])], True),
            with_paper(cell([r["k3"]["collisions"] for r in runs]), collisions),
            with_paper(cell([r["k3"]["avg_travel_time"] for r in runs]), att),
            with_paper(cell([r["train"]["first900_collisions"] for r in runs]), cc),
            with_paper(cell([r["k5"]["success_rate"] for r in runs], True), zero_shot),
            cell([r["train"]["train_episodes"] + r["train"]["phase1_episodes"] for r in runs]) + note + " |"]))
    planner = references["planner"]
    for name, k3, k5, split in (
            ("rule-based reference policy (privileged, centralized; not learned)", rule["3"], rule["5"],
             references["rule"]["split"]["k3"]),
            ("privileged planner (`tools/planner.py`: receding-horizon search; not learned)", planner["k3"],
             planner["k5"], planner["split"]["k3"])):
        lines.append(f"| {name} | – | {cell([k3['success_rate']], True)} | {cell([split['success_rate']], True)} | "
                     f"{k3['collisions']} | {cell([k3['avg_travel_time']])} | – | {cell([k5['success_rate']], True)} | – |")
    return lines


def seed_metrics(r, per=100):
    """(SR, collisions / per episodes, time-outs / per, ATT, SR z random, SR z zero, zero-shot SR)
    of one run's results; what a run was not evaluated on is NaN."""
    k3, nan = r.get("k3") or r["trained"], float("nan")
    return (k3["success_rate"], k3["collisions"] * per / k3["episodes"], k3["timeouts"] * per / k3["episodes"],
            k3["avg_travel_time"], r.get("random", {}).get("success_rate", nan),
            r.get("zero", {}).get("success_rate", nan), r.get("k5", {}).get("success_rate", nan))


def sr_cell(runs, constant):
    """Evaluation SR over seeds, and how many seeds collapsed to a constant policy: those whose
    (SR, collisions, time-outs, ATT) are exactly its evaluation's (constant: investigation.json's
    {name: metrics} of the constant policies on the same episodes)."""
    signature = lambda m: tuple(None if v != v else v for v in     # no success: ATT is NaN, here None
                                (m["success_rate"], m["collisions"], m["timeouts"], m["avg_travel_time"]))
    stopped = [(sum(signature(r["k3"]) == signature(m) for r in runs), name) for name, m in constant.items()]
    said = "; ".join(f"{n} of {len(runs)} seeds \"{name}\"" for n, name in stopped if n)
    return cell([r["k3"]["success_rate"] for r in runs], True) + (f" ({said})" if said else "")


def collisions_cell(runs):
    columns = list(zip(*map(seed_metrics, runs)))
    timeouts = float(np.mean(columns[2]))
    return cell(columns[1], ci=False) + (f" (+{fmt(timeouts)} time-outs)" if timeouts > 0 else "")


def ablation_table(investigation, analyses):
    """docs/investigation.md: the recipe with one of its changes undone at a time."""
    groups = by_variant(investigation["runs"])
    groups["d4"] = analyses["dim"]["4"]["eval"]
    lines = ["| the recipe, with one change undone | flags on top of `--preset recipe` | seeds | eval SR | "
             "eval collisions / 100 | SR, z random | SR, z zero | zero-shot SR |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for label, flags, variant in ABLATIONS:
        runs = groups[variant]
        columns = list(zip(*map(seed_metrics, runs)))
        if variant == "d4":            # analyses.json holds the trained-z evaluation only (400 episodes)
            sr, collisions = cell(columns[0], True), cell(columns[1], ci=False)
        else:
            sr, collisions = sr_cell(runs, investigation.get("constant", {})), collisions_cell(runs)
        lines.append(f"| {label} | {flags} | {len(runs)} | {sr} | {collisions} | " +
                     " | ".join(cell(columns[i], True, ci=False) for i in (4, 5, 6)) + " |")
    return lines


def variants_table(investigation, table2):
    """docs/investigation.md: every other variant we tried."""
    groups = {"investigation": by_variant(investigation["runs"]), "table2": by_variant(table2["runs"])}
    lines = ["| variant | flags | seeds | eval SR | eval collisions / 100 | ATT | SR, z random | SR, z zero | "
             "zero-shot SR | training episodes |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for label, flags, variant, source in OTHER_VARIANTS:
        runs = groups[source][variant]
        columns = list(zip(*map(seed_metrics, runs)))
        episodes = cell([r["train"]["train_episodes"] + r["train"]["phase1_episodes"] for r in runs])
        lines.append(f"| {label} | {flags} | {len(runs)} | {sr_cell(runs, investigation.get('constant', {}))} | "
                     f"{collisions_cell(runs)} | "
                     f"{cell(columns[3], ci=False)} | " + " | ".join(cell(columns[i], True, ci=False) for i in (4, 5, 6))
                     + f" | {episodes} |")
    return lines


def analyses_table(analyses, table2):
    """docs/analyses.md: each analysis of the paper, the paper's number beside ours."""
    recipe, paper = "recipe", "paper's configuration"
    master, pcas, dims, reward = analyses["master"], analyses["pca"], analyses["dim"], analyses["reward"]
    conditions = ("trained", "random", "zero")

    def proto(group, key, percent=False):
        return " / ".join(cell([r[c][key] for r in master[group]], percent) for c in conditions)

    def pca_stat(group, f, percent=False):
        return cell([f(r) for r in pcas[group]], percent)
    explained = lambda i: lambda r: (r["explained"] + [float("nan")] * 2)[i]
    probe = lambda r: r["probe"].get("balanced_accuracy", float("nan"))
    dim_sr = " / ".join(cell([x["trained"]["success_rate"] for x in dims[str(d)]["eval"]], True) for d in (2, 4, 8, 16))
    train_runs = by_variant(table2["runs"])
    to_half = {v: cell([r["train"]["episodes_to_sr50"] for r in train_runs[v]]) for v in ("recipe", "paper")}
    lines = ["| analysis | paper (one seed) | ours: the recipe | ours: the paper's configuration |", "|---|---|---|---|",
             f"| §5.2.1 (Eqs. 9–11, Fig. 4) mean episode reward R, z trained / random / zero | 56.6 / 25.7 / −304.7 | "
             f"{proto(recipe, 'mean_reward')} | {proto(paper, 'mean_reward')} |",
             f"| §5.2.1 SR, z trained / random / zero | – | {proto(recipe, 'success_rate', True)} | "
             f"{proto(paper, 'success_rate', True)} |",
             f"| §5.2.2 (Fig. 5) PCA of z: PC1 / PC2 explained variance | 63% / 13% | "
             f"{pca_stat(recipe, explained(0), True)} / {pca_stat(recipe, explained(1), True)} | "
             f"{pca_stat(paper, explained(0), True)} / {pca_stat(paper, explained(1), True)} |",
             f"| §5.2.2 spread of z over states (mean std over its d dimensions) | – | "
             f"{pca_stat(recipe, lambda r: r['z_spread'])} | {pca_stat(paper, lambda r: r['z_spread'])} |",
             f"| §5.2.2 dangerous (< 5 m) steps: their share | – | {pca_stat(recipe, lambda r: r['danger_share'], True)} | "
             f"{pca_stat(paper, lambda r: r['danger_share'], True)} |",
             f"| §5.2.2 dangerous steps told apart in z: linear probe, held-out balanced accuracy (0.5 = chance) | "
             f"(a picture) | {pca_stat(recipe, probe)} | {pca_stat(paper, probe)} |",
             f"| §5.2.3 (Figs. 6–8) SR for d = 2 / 4 / 8 / 16, single-phase | 70 / 80 / 78 / 72% | {dim_sr} | – |",
             f"| §3.5.2 mean instead of min Master reward: training / evaluation SR | 84% / 80% (min: 100%) | mean "
             f"{cell(reward['mean']['train_sr'], True)} / {cell(reward['mean']['eval_sr'], True)}; min "
             f"{cell(reward['recipe']['train_sr'], True)} / {cell(reward['recipe']['eval_sr'], True)} | – |",
             f"| §5.1 (Fig. 3) training dynamics: episodes until the training SR (moving 500) reaches 0.5 | SR near 1 "
             f"within ~180 episodes | {to_half['recipe']} (Table 2's runs) | {to_half['paper'].replace('–', 'never')} |"]
    return lines


def speed_table(table2):
    """docs/speed.md: the wall time of Table 2's training runs (their summary.json); a method with
    no runs in table2.json yet (the default until Table 2 is trained again) is left out."""
    groups = by_variant(table2["runs"])
    n = len(groups['recipe'])
    lines = [f"| run ({n} seed{'s' * (n > 1)}) | episodes | wall [s] | episodes / s | playing episodes / PPO updates |",
             "|---|---:|---:|---:|---:|"]
    span = lambda values, f="{:.0f}": f.format(min(values)) + ("" if f.format(min(values)) == f.format(max(values))
                                                              else "–" + f.format(max(values)))
    for variant, name, extra in (("default", "`python train.py --cores 1` (the default on one core)", 0),
                                 ("recipe", "`--preset recipe` (the studies' recipe)", 0),
                                 ("paper", "`--preset paper` (Phase 1's 900, then 900)", 0),
                                 ("qmixwd", "`python -m baselines.qmixwd` (100 demonstration episodes + 900)", 100),
                                 ("vn-maddpg", "`python -m baselines.vn_maddpg`", 0)):
        if variant not in groups:
            continue
        train = [r["train"] for r in groups[variant]]
        episodes = [t["train_episodes"] + t["phase1_episodes"] + extra for t in train]
        walls = [t["wall_seconds"] for t in train]
        rates = [e / w for e, w in zip(episodes, walls)]
        play = [t["sim_seconds"] / (t["sim_seconds"] + t["learn_seconds"]) for t in train if t.get("sim_seconds")]
        share = f"{np.mean(play):.0%} / {1 - np.mean(play):.0%}" if play else "–"
        lines.append(f"| {name} | {fmt(episodes[0])} | {span(walls)} | {span(rates)} | {share} |")
    return lines


def same_outcome_seeds(runs):
    """The largest group of seeds (from a variant's [(seed, results)]), at least two, whose
    evaluations agree in every metric: runs that end on the same deterministic policy, as far as
    100 episodes tell; [] if every seed's differs."""
    groups = {}
    for seed, r in runs:
        key = tuple(r["k3"][m] for m in ("success_rate", "collisions", "timeouts", "mean_reward"))
        groups.setdefault(key, []).append(seed)
    largest = max(groups.values(), key=len)
    return largest if len(largest) > 1 else []


def results_notes(table2, configurations):
    """docs/results.md: the figures of Table 2 that its notes cite, each block in its place;
    configurations: splits/72.json's content (what a simple behaviour solves with 5 learners)."""
    groups, seeded = by_variant(table2["runs"]), by_variant_and_seed(table2["runs"])
    t = {v: [r["train"] for r in runs] for v, runs in groups.items()}
    sr = lambda v, c="k3": cell([r[c]["success_rate"] for r in groups[v]], True)
    mean = lambda v, f: cell([f(r) for r in groups[v]], ci=False)        # over the seeds, NaNs left out
    recipe_episodes, paper = t["recipe"][0]["train_episodes"], t["paper"]
    converged = sum(x["phase1_converged"] for x in paper)
    same = same_outcome_seeds(seeded["paper"])
    learned = [v for v in TABLE2 if v != "paper" and v in groups]      # a method with no runs yet is left out
    atts = [float(np.nanmean([r["k3"]["avg_travel_time"] for r in groups[v]])) for v in learned]
    cc = lambda v: mean(v, lambda r: r["train"]["first900_collisions"])
    over = " (mean over seeds)" if len(groups["recipe"]) > 1 else ""
    simple = collections.Counter(c["simple_5"] for c in configurations if c["simple_5"])
    # the status speaks for `python train.py`'s default, or for the recipe while Table 2 has no runs of it
    main, control, named = (("default", "default-no-master", "the default") if {"default", "default-no-master"}
                            <= set(groups) else ("recipe", "no-master", "the recipe"))
    main_episodes = t[main][0]["train_episodes"]
    return {
        "status": [
            f"On {'seeds ' + ', '.join(s for s, _ in seeded[main]) if len(groups[main]) > 1 else 'seed ' + seeded[main][0][0]} "
            f"of these 72 {named} succeeds in {sr(main)} of the evaluation episodes ({mean(main, lambda r: r['k3']['collisions'])} "
            f"collisions in 100) and the same Workers trained with no Master in {sr(control)} "
            f"({mean(control, lambda r: r['k3']['collisions'])}), with {main_episodes // 900}× the paper's budget "
            f"({main_episodes:,} episodes against 900); the paper's configuration succeeds in {sr('paper')}."],
        "table2-intro": [
            (f"Ours are the mean ± 95% confidence interval over the {len(groups['recipe'])} seeds (Student t); the "
             "paper's MAPS numbers are one seed (42)." if len(groups["recipe"]) > 1 else
             f"Ours are one seed ({seeded['recipe'][0][0]}), like the paper's MAPS numbers (42).") +
            f" CC counts collisions in the first 900 training episodes after Phase 1 (the "
            f"paper's budget). The recipe trains on for {recipe_episodes - 900:,} more episodes "
            f"({cell([x['train_collisions'] for x in t['recipe']])} collisions in all), and the imitation rows count "
            f"their {fmt(t['imitate'][0]['train_episodes'])} imitation episodes. The paper's configuration trains for "
            f"{fmt(paper[0]['phase1_episodes'] + paper[0]['train_episodes'])} episodes: Phase 1's "
            f"{fmt(paper[0]['phase1_episodes'])}, "
            + (f"in which {converged or 'none'} of the {len(paper)} seeds reach{'es' * (converged < 2)} its convergence "
               "criterion" if len(paper) > 1 else f"which {'reaches' if converged else 'does not reach'} its convergence "
               "criterion") + f", then {fmt(paper[0]['train_episodes'])}."
            + (f" Seeds {', '.join(same[:-1])} and {same[-1]} of the paper's configuration end on the same evaluation, "
               "metric for metric (the same deterministic outcomes)." if same else "")],
        "table2-training": [
            f"- **Training collisions, and evaluation after training.** The first 900 training episodes hold "
            f"{cc('recipe')} collisions for the recipe{over}, {cc('no-master')} for the Workers with no Master, "
            f"{cc('qmixwd')} for QMIXwD and {cc('vn-maddpg')} for VN-MADDPG. Evaluated after training, the recipe (after "
            f"{recipe_episodes:,} episodes) succeeds in {sr('recipe')}, QMIXwD and VN-MADDPG (after 900; we did not train "
            f"them longer) in {sr('qmixwd')} and {sr('vn-maddpg')}."],
        "table2-att": [
            f"- **Travel times.** The methods of the table that learned cross in {fmt(min(atts))}–{fmt(max(atts))} steps "
            f"on average ({'the mean over seeds; ' if over else ''}the privileged rule policy: {table2['rule']['3']['avg_travel_time']:.2f}, "
            f"the paper's configuration: {mean('paper', lambda r: r['k3']['avg_travel_time'])}); the paper reports "
            f"{PAPER_TABLE2['recipe'][2]} for MAPS and {PAPER_TABLE2['vn-maddpg'][2]}–{PAPER_TABLE2['qmixwd'][2]} for its "
            "baselines."],
        "table2-zero-shot": [
            f"- **The zero-shot number.** With every vehicle learning, a simple behaviour solves {sum(simple.values())} of the "
            f"{len(configurations)} five-learner variants ({', '.join(f'{b}: {n}' for b, n in simple.most_common())}; "
            "`simple_5` in splits/72.json), so a policy that never coordinates can still score there; the paper's "
            f"configuration gets {sr('paper', 'k5')} zero-shot, the recipe {sr('recipe', 'k5')}."],
        "table2-imitation": [
            f"- **Imitation with the same networks.** Imitation of the rule policy (`--preset paper --imitate`: DAgger, "
            f"gradient through z; a diagnostic, not the paper's method) reaches {sr('imitate')}, and zero or random z "
            f"give {sr('imitate', 'zero')} and {sr('imitate', 'random')}. With no Master (z = 0) imitation reaches "
            f"{sr('imitate-no-master')}."]}


def rule_line(table2):
    """docs/scenarios.md: the rule-based reference policy on the evaluation episodes."""
    k3, k5 = table2["rule"]["3"], table2["rule"]["5"]
    return [f"On the {k3['episodes']} evaluation episodes (`python evaluate.py --rule`, seed 0) the rule policy "
            f"succeeds in {k3['success_rate']:.0%} with {k3['collisions']} collisions, ATT {k3['avg_travel_time']:.2f} "
            f"steps and mean episode reward {k3['mean_reward']:.1f}; with 5 learners, {k5['success_rate']:.0%}."]


def planner_line(generalization):
    """docs/scenarios.md: the planner, and the rule policy, on the 72 and on the test split."""
    planner, rule = generalization["references"]["planner"], generalization["references"]["rule"]["split"]["k3"]
    k3, k5, split = planner["k3"], planner["k5"], planner["split"]["k3"]
    return [f"On the {k3['episodes']} evaluation episodes of the 72 (`python evaluate.py --planner`, seed 0) the planner "
            f"succeeds in {k3['success_rate']:.0%} with {k3['collisions']} collisions and ATT {k3['avg_travel_time']:.2f} "
            f"steps; with 5 learners, {k5['success_rate']:.0%}. On the {split['episodes']} configurations of "
            f"{generalization['split']}, each once (`python evaluate.py --planner --scenarios {generalization['split']} "
            f"--each`), it succeeds in {split['success_rate']:.1%} with ATT {split['avg_travel_time']:.2f} steps "
            f"({planner['split']['k5']['success_rate']:.1%} with 5 learners); the rule policy in "
            f"{rule['success_rate']:.1%}, with {rule['collisions']} collisions."]


def pretrained_blocks(pretrained):
    """The README's text about the committed networks, from pretrained/made_by.json (written by
    `python -m research.experiments pretrained`) and summary.json: the output of `python evaluate.py`
    and of `python train.py` as they printed it, their times, and the GIF's caption."""
    with open(f"{pretrained}/made_by.json") as f:
        made = json.load(f)
    with open(f"{pretrained}/summary.json") as f:
        summary = json.load(f)
    ev, vector, trained, gif, m = made["evaluate"], made["evaluate_vector"], made["train"], made["gif"], made["metrics"]
    cpus = f"{made['machine']['cpus']}-CPU machine"
    same = "the same table" if vector["output"] == ev["output"] else f"`{vector['output'].splitlines()[1]}`"
    solved = round(m["success_rate"] * m["episodes"])
    learners = {3: "three", 5: "five"}.get(m["learners"], str(m["learners"]))
    return {
        "evaluate": ["```", "$ python evaluate.py", *ev["output"].splitlines(), "```"],
        "evaluate-note": [
            f"{m['episodes']} deterministic episodes drawn from the 72 configurations, every one of which needs "
            f"coordination: {ev['wall_seconds']} s of wall time ({ev['cpu_seconds']} s of CPU) on a {cpus}; "
            f"`--sim vector` plays them on the vector env and prints {same} in {vector['wall_seconds']} s "
            f"({vector['cpu_seconds']} s of CPU). `pretrained/` is `python train.py` (seed {made['seed']}) trained on "
            f"these 72 by this code: {trained['training_success_last_500']:.1%} training success over its last 500 "
            "episodes (`pretrained/made_by.json` holds each command, its output and its times)."],
        "train": ["```", "$ python train.py", *trained["output"].splitlines(), "```"],
        "train-note": [
            f"The whole command took {trained['wall_seconds']:.0f} s of wall time ({summary['wall_seconds']:.0f} s of "
            f"it training) and {trained['cpu_seconds']:.0f} s of CPU."],
        "gif": gif_caption(gif, learners, f"one of the {solved} in {m['episodes']} episodes they solve")}


APPROACH_NAMES = {"N": "north", "E": "east", "S": "south", "W": "west"}
MOVES = {"straight": "going straight", "left": "turning left", "right": "turning right"}


def gif_caption(gif, learners, solved):
    """The README's GIF and its caption, from made_by.json's "gif" record: its configuration and
    command and, where the record says (experiments.first_yielding_seed), which learner yields to
    which; solved: what share of the evaluation episodes the networks solve, in words."""
    y = gif.get("yield")
    who = lambda v: f"the {APPROACH_NAMES[v['approach']]} learner {MOVES[v['turn']]}"
    said = f"{solved}, in which {who(y)} slows down for {who(y['to'])}, which crosses first" if y else solved
    return [f"![One episode of the pretrained MAPS networks on configuration {gif['scenario']}: the {learners} green "
            "learners cross without a collision](docs/episode.gif)",
            "", f"*The committed `pretrained/` networks on configuration {gif['scenario']}, which every learner doing "
            f"the same thing cannot solve (`{gif['command']}`): {said}. Learners are green, background vehicles blue.*"]


SPLIT_SR = lambda r: r["split"]["k3"]["success_rate"]      # one run's SR on the test split
TARGETS = [   # (the target, one run's measure, its unit, its bound, whether higher is better)
    ("SR on the 72 ≥ 97%", lambda r: r["k3"]["success_rate"], "%", 0.97, True),
    ("collisions on the 72 ≤ 2 / 100", lambda r: 100 * r["k3"]["collisions"] / r["k3"]["episodes"], "", 2, False),
    ("zero-shot SR (5 learners) on the 72 ≥ 85%", lambda r: r["k5"]["success_rate"], "%", 0.85, True),
    ("trained z ahead of random and of zero z by ≥ 20 points on the 72 (each seed against the better of the two)",
     lambda r: r["k3"]["success_rate"] - max(r["random"]["success_rate"], r["zero"]["success_rate"]), "points", 0.20,
     True),
    ("SR on the test split ≥ 90%", SPLIT_SR, "%", 0.90, True)]
MASTER_GAIN = 0.10     # MAPS ahead of its no-Master control on the 72 by this much
PLANNER_SHARE = 0.9    # and on the test split, at least this share of the planner's SR
DEFAULT_MINUTES = 5    # `python train.py` on 2 cores
DEFAULT = f"{TABLE2_NAMES['default']} (Table 2)"     # `python train.py`: the targets' first column


def learned_runs(data):
    """({name: [one record per seed]}, {name: its no-Master control's name}) of every learned
    policy the results hold: Table 2's methods (with their test-split evaluation from
    generalization.json, seed by seed), the scaling study's rows and the ceiling's runs."""
    unseen = {v: dict(pairs) for v, pairs in by_variant_and_seed(data["generalization"]["runs"]).items()}
    table2 = lambda v: f"{TABLE2_NAMES[v]} (Table 2)"
    scaling = lambda v, t, episodes: f"{SCALING_VARIANTS[v][0].split(' (')[0]}, {t}, {episodes:,} (the scaling study)"
    runs = {table2(v): [{**r, **({"split": unseen[v][seed]["split"]} if seed in unseen.get(v, {}) else {})}
                        for seed, r in pairs] for v, pairs in by_variant_and_seed(data["table2"]["runs"]).items()}
    controls = {table2("default"): table2("default-no-master"), table2("recipe"): table2("no-master")}
    for (v, t, episodes), records in scaling_groups(data["scaling"]["runs"]):
        runs[scaling(v, t, episodes)] = records
        controls[scaling("maps", t, episodes)] = scaling("no-master", t, episodes)
    for r in data["ceiling"]["runs"].values():
        runs.setdefault(f"the ceiling's {r['run']}: {CEILING_RUNS[r['run']][0].split(' (')[0]}", []).append(r)
    runs = {name: records for name, records in runs.items() if records}
    return runs, {name: control for name, control in controls.items() if name in runs and control in runs}


def measure_or_nan(measure, record):
    """measure(record), or NaN where the record was not evaluated on it (a baseline has no z)."""
    try:
        return measure(record)
    except KeyError:
        return np.nan


def targets_table(data, pretrained):
    """docs/results.md: each target for the default on the rebuilt sets, what the default reaches
    (Table 2's seeds of `python train.py`) and whether its mean over seeds meets it, and the best
    mean of any learned policy in the results, named. While table2.json has no runs of the default,
    its cells are "–"."""
    runs, controls = learned_runs(data)
    lines = ["| target | the default: `python train.py` over its seeds | met | the best of any learned policy in the "
             "results (its mean over seeds) | met |", "|---|---:|:---:|---|:---:|"]

    def row(target, means, shown, bound, higher):
        """A line of the table: means {name: mean over seeds}, shown(name) the cell of a mean; the
        bound is met within rounding (0.6 - 0.5 meets 0.1)."""
        met = lambda name: "yes" if round((means[name] - bound) * (1 if higher else -1), 9) >= 0 else "no"
        best = max(means, key=lambda name: means[name] if higher else -means[name])
        seeds = f"{len(runs[best])} seed{'s' * (len(runs[best]) > 1)}"
        ours = (shown(DEFAULT), met(DEFAULT)) if DEFAULT in means else ("–", "–")
        lines.append(f"| {target} | {ours[0]} | {ours[1]} | {shown(best)}: {best}, {seeds} | {met(best)} |")

    planner = data["generalization"]["references"]["planner"]["split"]["k3"]["success_rate"]
    share = (f"SR on the test split ≥ {PLANNER_SHARE} × the planner's {cell([planner], True)}", SPLIT_SR, "%",
             PLANNER_SHARE * planner, True)
    for target, measure, unit, bound, higher in [*TARGETS, share]:
        measured = {name: [measure_or_nan(measure, r) for r in records] for name, records in runs.items()}
        measured = {name: values for name, values in measured.items() if np.isfinite(values).any()}
        row(target, {name: np.nanmean(values) for name, values in measured.items()},
            lambda name: cell(measured[name], bool(unit)).replace("%", "%" if unit == "%" else " points"), bound, higher)
    sr = lambda name: np.mean([r["k3"]["success_rate"] for r in runs[name]])
    gains = {name: sr(name) - sr(control) for name, control in controls.items()}
    row(f"MAPS ahead of its no-Master control on the 72 by ≥ {100 * MASTER_GAIN:.0f} points (the difference of their "
        "means)", gains, lambda name: f"{100 * gains[name]:+.3g} points", MASTER_GAIN, True)
    with open(f"{pretrained}/made_by.json") as f:
        made = json.load(f)
    within = "yes" if made["train"]["wall_seconds"] <= 60 * DEFAULT_MINUTES else "no"
    lines.append(f"| `python train.py` within {DEFAULT_MINUTES} minutes on 2 cores | {made['train']['wall_seconds']:.0f} "
                 f"s (seed {made['seed']}, {made['machine']['cpus']} CPUs, pretrained/made_by.json) | {within} | – | – |")
    return lines


def load_results(results):
    """{name: content} of results/table2.json, investigation.json, analyses.json, generalization.json,
    levers.json, scaling.json, ceiling.json, the capacity checks' (CAPACITY), failures.json and, once
    measured, the OPTIONAL ones (default.json)."""
    data = {}
    for name in ("table2", "investigation", "analyses", "generalization", "levers", "scaling", "ceiling", *CAPACITY,
                 "failures", *OPTIONAL):
        if name in OPTIONAL and not os.path.isfile(f"{results}/{name}.json"):
            continue
        with open(f"{results}/{name}.json") as f:
            data[name] = json.load(f)
    return data


def not_measured(name):
    """The block of a table whose OPTIONAL results file is not there yet: the command that writes it."""
    return [f"Not measured yet: `{OPTIONAL[name]}` writes results/{name}.json, and `python -m research.tables` "
            "renders its table here."]


def measured_by(record):
    """A results file's "made_by" in words: a record of this code's (experiments.provenance()) as its
    command, date and machine; a sentence (what an earlier version of the code measured) as it is."""
    if isinstance(record, str):
        return record
    m, changed = record["machine"], record["uncommitted_py"]
    return (f"Measured by `{record['command']}` on {record['date'][:10]} ({m['cpus']} CPUs, Python {m['python']}, "
            f"torch {m['torch']}, highway-env {m['highway_env']})"
            + (f", with uncommitted changes to {', '.join(changed)}" if changed else ""))


def made_by(named):
    """The line that says what made the results JSONs {name: content} ("made_by"), each named when
    they differ; [] when none says."""
    said = {name: measured_by(d["made_by"]) for name, d in named.items() if "made_by" in d}
    if len(set(said.values())) > 1:
        return ["_" + "; ".join(f"results/{name}.json: {line}" for name, line in said.items()) + "._"]
    return [f"_{next(iter(said.values()))}._"] if said else []


def doc_tables(root="."):
    """{name: markdown} of every generated doc table, from results/*.json, each followed by the
    line saying who made its results (if they say), and of the README's blocks about pretrained/."""
    data = load_results(f"{root}/results")
    table2, investigation, analyses = data["table2"], data["investigation"], data["analyses"]
    generalization = data["generalization"]
    tables = {"table2": headline_table(table2, generalization), "ablations": ablation_table(investigation, analyses),
              "variants": variants_table(investigation, table2), "analyses": analyses_table(analyses, table2),
              "training-speed": speed_table(table2), "rule": rule_line(table2),
              "generalization": generalization_table(generalization), "planner": planner_line(generalization),
              "levers": split_summary([v for v in VARIANTS if v.startswith("lever-")], data["levers"]["runs"]),
              "scaling": scaling_lines(data["scaling"]), "scaling-sweep": sweep_lines(data["scaling"]),
              "scaling-cost": cost_lines(data["scaling"]), "scaling-fresh": fresh_lines(data["scaling"]),
              "ceiling": ceiling_lines(data["ceiling"]), **{name: capacity_lines(data[name]) for name in CAPACITY},
              "failures": failures_lines(data["failures"]),
              "targets": targets_table(data, f"{root}/pretrained"),
              "default": (default_summary(list(dict.fromkeys([*DEFAULT_STUDY, *by_variant(data["default"]["runs"])])),
                                          data["default"]["runs"]) if "default" in data else not_measured("default")),
              **{name: (lines(data["set_master"]["runs"]) if "set_master" in data else not_measured("set_master"))
                 for name, lines in (("set-master", set_lines), ("set-master-goals", set_goal_lines))}}
    for name, lines in tables.items():
        label = made_by({source: data[source] for source in SOURCES[name] if source in data})
        tables[name] = lines + [""] + label if label else lines
    with open(f"{root}/splits/72.json") as f:
        configurations = json.load(f)
    for name, lines in results_notes(table2, configurations).items():     # the intro says what made them all
        label = made_by({"table2": table2}) if name == "table2-intro" else []
        tables[name] = lines + [""] + label if label else lines
    tables.update(pretrained_blocks(f"{root}/pretrained"))
    return {name: "\n".join(lines) for name, lines in tables.items()}


def render_doc(text, tables):
    """text with the block between each <!-- NAME:start --> and <!-- NAME:end --> replaced by
    tables[NAME]. An unknown NAME is an error."""
    def replace(match):
        if match.group(2) not in tables:
            raise KeyError(f"no generated table named {match.group(2)!r}")
        return f"{match.group(1)}\n{tables[match.group(2)]}\n{match.group(3)}"
    return re.sub(r"(<!-- ([\w-]+):start -->)\n.*?\n?(<!-- \2:end -->)", replace, text, flags=re.S)


def write_docs(root=".", check=False):
    """Render every generated table into its file, and the made-by line into results/NAME.md for
    each results JSON that says who made it (check=True: write nothing). Returns the files whose
    committed text differs from the rendering."""
    tables, stale = doc_tables(root), []
    files = {path: (tables, [n for n, p in DOC_TABLES.items() if p == path]) for path in set(DOC_TABLES.values())}
    for name, data in load_results(f"{root}/results").items():       # the made-by line of results/NAME.md
        block = {"made-by": "\n".join(made_by({name: data}))} if made_by({name: data}) else {}
        files[f"results/{name}.md"] = (block, list(block))
    for path, (blocks, names) in sorted(files.items()):
        with open(f"{root}/{path}") as f:
            text = f.read()
        if path.startswith("results/") and names and "<!-- made-by:start -->" not in text:
            title, _, rest = text.partition("\n\n")      # a report written since: its block goes under the title
            text = f"{title}\n\n<!-- made-by:start -->\n<!-- made-by:end -->\n\n{rest}"
        for name in names:
            if f"<!-- {name}:start -->" not in text:
                raise KeyError(f"{path} has no <!-- {name}:start --> marker")
        new = render_doc(text, blocks)
        if new != text:
            stale.append(path)
            if not check:
                with open(f"{root}/{path}", "w") as f:
                    f.write(new)
    return stale


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m research.tables")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a table is stale")
    args = parser.parse_args(argv)
    stale = write_docs(ROOT, check=args.check)
    print(("stale: " if args.check else "rewritten: ") + ", ".join(stale) if stale else "the doc tables are up to date")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
