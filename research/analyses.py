"""The paper's analyses, over seeds: results/analyses.md and results/figures/analysis_*.png.

    python -m research.analyses                       # all of them, 5 seeds (trains what is missing)
    python -m research.analyses --only master pca     # some of them
    python -m research.analyses --seeds 42 --episodes 100  # a quick look
    python -m research.analyses --no-train            # only the runs that exist
    python -m research.analyses --ray HOST:6379       # on a Ray cluster (pip install ray; shared storage)

1. master:   the Master's contribution (§5.2.1, Eqs. 9-11, Fig. 4): Workers fixed, z trained /
             U(-1, 1)^d / zero at inference; SR and the mean cumulative episode reward R.
2. pca:      the proto-plan embedding (§5.2.2, Fig. 5): z of every evaluation step, labelled
             dangerous when two vehicles are closer than 5 m; PCA to 2-D, explained variance, and a
             linear probe's held-out accuracy (how separable the labels are in z).
3. dim:      the embedding dimension d in {2, 4, 8, 16} (§5.2.3, Figs. 6-8), single-phase
             training (research.experiments.VARIANTS d2..d16): SR, value-loss curves, reward distribution.
4. reward:   min (Eq. 8) against mean aggregation of the Master's reward (§3.5.2).
5. dynamics: training curves (Fig. 3): SR, collision rate, R and ATT, moving average 20, the mean
             over seeds and a 95% band.

Runs live in runs/analyses/<variant>-seed<S> and are trained by research.experiments.train_run: "recipe"
(`--preset recipe`), "paper" (`--preset paper`), "mean", "d2".."d16". Each analysis of a trained
policy is run on the recipe and, where the paper's configuration gives anything to look at, on it
too. Numbers are the mean ± 95% CI over seeds (t distribution), then every seed.
"""
import json
import os
import sys

import numpy as np
import torch

import scenarios as S
from evaluate import evaluate, load_policy, load_run, make_env, maps_policy
from research.experiments import add_ray_argument, job_pool, mean_ci, plot_dynamics, provenance, pyplot, train_run
from train import SEEDS, Parser, check_folder, entry_point, moving_average, number, read_episodes

ANALYSES = ["master", "pca", "dim", "reward", "dynamics"]
PROTO_CONDITIONS = ["trained", "random", "zero"]                       # Eqs. 9, 10, 11
PAPER_PROTO_REWARD = {"trained": 56.6, "random": 25.7, "zero": -304.7}   # §5.2.1
PAPER_PCA = (0.63, 0.13)                                              # §5.2.2: PC1, PC2
PAPER_DIM_SR = {2: 0.70, 4: 0.80, 8: 0.78, 16: 0.72}                  # §5.2.3
PAPER_MEAN_SR = {"train": 0.84, "eval": 0.80}                         # §3.5.2
DIMS = [2, 4, 8, 16]
DANGER_DISTANCE = 5.0      # [m] §5.2.2


# --- the tools (unit-tested) ---------------------------------------------------------------------
def pca(x, k=2):
    """Principal components of the rows of x: (projection (N, k), explained-variance ratio of
    every component). A constant x has no variance to explain: its ratios are NaN."""
    centred = x - x.mean(0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    variance = s ** 2
    ratio = variance / variance.sum() if variance.sum() > 1e-12 else np.full(len(s), np.nan)
    return centred @ vt[:k].T, ratio


def linear_probe(x, y, train, steps=500, lr=0.1, seed=0):
    """Logistic regression of the boolean labels y on x, fitted on the rows where `train` is True
    and scored on the others: held-out accuracy, balanced accuracy (the mean of the two classes'
    recalls: 0.5 is chance whatever the imbalance) and the majority-class accuracy to beat."""
    x = torch.as_tensor(x, dtype=torch.float32)
    x = (x - x[train].mean(0)) / (x[train].std(0) + 1e-6)
    y = torch.as_tensor(y, dtype=torch.float32)
    train = torch.as_tensor(train)
    torch.manual_seed(seed)
    layer = torch.nn.Linear(x.shape[1], 1)
    positive = y[train].mean().clamp(1e-3, 1 - 1e-3)           # balance the classes in the loss
    weight = torch.where(y[train] > 0, 0.5 / positive, 0.5 / (1 - positive))
    optimizer = torch.optim.Adam(layer.parameters(), lr=lr)
    for _ in range(steps):
        loss = torch.nn.functional.binary_cross_entropy_with_logits(layer(x[train]).squeeze(-1), y[train], weight)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        predicted = layer(x[~train]).squeeze(-1) > 0
    truth = y[~train] > 0
    recalls = [(predicted[truth == c] == c).float().mean().item() for c in (True, False) if (truth == c).any()]
    majority = max(truth.float().mean().item(), 1 - truth.float().mean().item())
    return {"accuracy": (predicted == truth).float().mean().item(), "balanced_accuracy": float(np.mean(recalls)),
            "majority": majority}


def collect_proto_plans(env, master, worker, episodes, seed):
    """Play the deterministic policy; return z at every decision (N, d), its danger label (N,)
    (min_distance() < 5 m at that state) and the episode it belongs to (N,)."""
    policy = maps_policy(master, worker)
    z, danger, episode = [], [], []

    def recording(obs, env):
        z.append(master(torch.as_tensor(obs["master"])).numpy())
        danger.append(env.min_distance() < DANGER_DISTANCE)
        episode.append(episode[-1] + (env.steps == 0) if episode else 0)   # steps == 0: a new one
        return policy(obs, env)
    with torch.no_grad():
        evaluate(env, recording, episodes, seed)
    return np.array(z), np.array(danger), np.array(episode)


# --- the per-run jobs (run in parallel processes) -------------------------------------------------
def eval_job(args):
    """Evaluate one run under each z condition asked for: {condition: evaluate.evaluate's metrics}."""
    out, episodes, conditions = args
    torch.set_num_threads(1)
    results = {}
    with torch.no_grad():
        for proto in conditions:
            cfg, policy = load_policy(out, proto, 0)
            results[proto] = evaluate(make_env(cfg, S.configurations()), policy, episodes, 0)
    return results


def pca_job(args):
    """Analysis 2 for one run: PCA of z and the linear probe (train on the first 70% of the
    episodes, test on the rest)."""
    out, episodes = args
    torch.set_num_threads(1)
    cfg, master, worker = load_run(out)
    z, danger, episode = collect_proto_plans(make_env(cfg, S.configurations()), master, worker, episodes, 0)
    projection, ratio = pca(z)
    train = episode < int(0.7 * episodes)
    probe = linear_probe(z, danger, train) if danger[train].any() and danger[~train].any() else {}
    return {"steps": len(z), "danger_share": float(danger.mean()), "explained": ratio.tolist(),
            "z_spread": float(z.std(0).mean()), "probe": probe,
            "projection": projection.tolist(), "danger": danger.tolist()}


# --- the report ------------------------------------------------------------------------------------
def runs_of(root, variant, seeds):
    return [f"{root}/{variant}-seed{s}" for s in seeds if os.path.isfile(f"{root}/{variant}-seed{s}/summary.json")]


def stat_row(name, paper, values, fmt="{:.3g}"):
    """| name | paper | mean ± CI | per seed |"""
    per_seed = ", ".join(fmt.format(v) for v in values)
    return f"| {name} | {paper} | {mean_ci(values)} | {per_seed} |"


def master_analysis(groups, episodes, map_jobs):
    lines = ["## 1. Contribution of the Master (§5.2.1, Eqs. 9-11)", "",
             f"Workers fixed; z at inference from the trained Master (Eq. 9), U(-1, 1)^d drawn each step (Eq. 10) "
             f"or zero (Eq. 11); {episodes} deterministic evaluation episodes per condition and seed (seed 0). "
             "R: mean cumulative episode reward (sum over learners of Eq. 7).", "",
             "| run, condition | paper R | R: mean ± 95% CI | R per seed | SR: mean ± 95% CI | SR per seed |",
             "|---|---|---|---|---|---|"]
    data = {}
    for label, outs in groups.items():
        results = map_jobs(eval_job, [(o, episodes, PROTO_CONDITIONS) for o in outs])
        data[label] = results
        for proto in PROTO_CONDITIONS:
            r = [x[proto]["mean_reward"] for x in results]
            sr = [x[proto]["success_rate"] for x in results]
            lines.append(f"| {label}, z {proto} | {PAPER_PROTO_REWARD[proto]} | {mean_ci(r)} | "
                         f"{', '.join(f'{v:.1f}' for v in r)} | {mean_ci(sr)} | {', '.join(f'{v:.2f}' for v in sr)} |")
    plt = pyplot()
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 4), squeeze=False)
    for ax, (label, results) in zip(axes[0], data.items()):
        for n, proto in enumerate(PROTO_CONDITIONS):
            r = [x[proto]["mean_reward"] for x in results]
            ax.bar(n, np.mean(r), color=f"C{n}", alpha=0.6)
            ax.scatter([n] * len(r), r, color="k", s=10, zorder=3)
            ax.scatter(n, PAPER_PROTO_REWARD[proto], marker="x", color="r", s=60, zorder=4,
                       label="paper" if n == 0 else None)
        ax.set(xticks=range(3), xticklabels=[f"z {p}" for p in PROTO_CONDITIONS], ylabel="mean episode reward R",
               title=f"{label} ({len(results)} seeds x {episodes} episodes)")
        ax.axhline(0, color="k", lw=0.5)
        ax.legend()
    fig.tight_layout()
    return lines, data, fig


def pca_analysis(groups, episodes, map_jobs):
    lines = ["## 2. Proto-plan embedding (§5.2.2)", "",
             f"z of every decision of {episodes} deterministic evaluation episodes (seed 0), labelled dangerous when "
             f"two vehicles on the road are closer than {DANGER_DISTANCE:g} m (centre to centre) in the state the Master "
             "reads. PCA over all steps of one run; linear probe: logistic regression of the label on z, fitted "
             "on the first 70% of the episodes, scored on the rest (balanced accuracy: 0.5 is chance).", "",
             "| run, quantity | paper | mean ± 95% CI | per seed |", "|---|---|---|---|"]
    data = {}
    for label, outs in groups.items():
        results = map_jobs(pca_job, [(o, episodes) for o in outs])
        data[label] = results
        explained = [r["explained"] + [np.nan] * 2 for r in results]
        probes = [r["probe"] for r in results]
        lines += [stat_row(f"{label}, PC1 explained variance", f"{PAPER_PCA[0]:.2f}", [e[0] for e in explained], "{:.2f}"),
                  stat_row(f"{label}, PC2 explained variance", f"{PAPER_PCA[1]:.2f}", [e[1] for e in explained], "{:.2f}"),
                  stat_row(f"{label}, spread of z (mean std over dims)", "–", [r["z_spread"] for r in results], "{:.3f}"),
                  stat_row(f"{label}, dangerous steps (share)", "–", [r["danger_share"] for r in results], "{:.3f}"),
                  stat_row(f"{label}, probe held-out balanced accuracy", "(picture only)",
                           [p.get("balanced_accuracy", np.nan) for p in probes], "{:.2f}"),
                  stat_row(f"{label}, probe held-out accuracy", "–", [p.get("accuracy", np.nan) for p in probes], "{:.2f}"),
                  stat_row(f"{label}, majority-class accuracy", "–", [p.get("majority", np.nan) for p in probes], "{:.2f}")]
        lines.append(f"| {label}, steps analysed per seed | – | – | {', '.join(str(r['steps']) for r in results)} |")
    plt = pyplot()
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 4.5), squeeze=False)
    for ax, (label, results) in zip(axes[0], data.items()):
        r = results[0]                           # the first seed (42 by default)
        p, danger = np.array(r["projection"]), np.array(r["danger"], bool)
        if p.shape[1] < 2:
            p = np.column_stack([p, np.zeros(len(p))])
        ax.scatter(*p[~danger].T, s=4, alpha=0.4, label="safe")
        ax.scatter(*p[danger].T, s=8, alpha=0.8, color="C3", label=f"dangerous (< {DANGER_DISTANCE:g} m)")
        ax.set(xlabel=f"PC1 ({r['explained'][0]:.0%})" if r["explained"][0] == r["explained"][0] else "PC1",
               ylabel="PC2", title=f"{label}, first seed, {r['steps']} steps, spread of z {r['z_spread']:.3f}")
        ax.legend()
    fig.tight_layout()
    return lines, data, fig


def dim_analysis(root, seeds, episodes, map_jobs):
    lines = ["## 3. Embedding dimension (§5.2.3)", "",
             "Single-phase training (experiments.VARIANTS `d2`..`d16`): 3 learners from the first episode, no "
             "Phase 1, joint updates, 5,000 episodes, otherwise the recipe; the paper's single-phase setup is not "
             f"described further. SR over {episodes} deterministic evaluation episodes (seed 0).", "",
             "| d | paper SR | SR: mean ± 95% CI | SR per seed | collisions per seed | R: mean ± 95% CI |",
             "|---|---|---|---|---|---|"]
    data = {}
    for d in DIMS:
        outs = runs_of(root, f"d{d}", seeds)
        data[d] = {"runs": outs, "eval": map_jobs(eval_job, [(o, episodes, ["trained"]) for o in outs])}
        ev = [x["trained"] for x in data[d]["eval"]]
        sr = [e["success_rate"] for e in ev]
        lines.append(f"| {d} | {PAPER_DIM_SR[d]:.2f} | {mean_ci(sr)} | {', '.join(f'{v:.2f}' for v in sr)} | "
                     f"{', '.join(str(e['collisions']) for e in ev)} | {mean_ci([e['mean_reward'] for e in ev])} |")
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for n, d in enumerate(DIMS):
        ev = [x["trained"] for x in data[d]["eval"]]
        sr = [e["success_rate"] for e in ev]
        axes[0].bar(n, np.mean(sr), color=f"C{n}", alpha=0.6)
        axes[0].scatter([n] * len(sr), sr, color="k", s=10, zorder=3)
        axes[0].scatter(n, PAPER_DIM_SR[d], marker="x", color="r", s=60, zorder=4, label="paper" if n == 0 else None)
        for module, style in (("master", "-"), ("worker", "--")):
            curves = [[row[f"{module}/value_loss"] for row in map(json.loads, open(f"{o}/updates.jsonl"))]
                      for o in data[d]["runs"]]
            length = min(map(len, curves))
            axes[1].plot(moving_average(np.mean([c[:length] for c in curves], 0), 10), style, color=f"C{n}",
                         label=f"d={d} {module}")
    axes[2].boxplot([[r for x in data[d]["eval"] for r in x["trained"]["episode_rewards"]] for d in DIMS])
    axes[0].set(xticks=range(len(DIMS)), xticklabels=[f"d={d}" for d in DIMS], ylabel="evaluation SR", ylim=(0, 1),
                title=f"SR ({len(seeds)} seeds x {episodes} episodes)")
    axes[0].legend()
    axes[1].set(xlabel="PPO update (32 episodes each)", ylabel="value loss (moving average 10)", yscale="log",
                title="value loss, mean over seeds")
    axes[1].legend(fontsize=7, ncol=2)
    axes[2].set(xticks=range(1, len(DIMS) + 1), xticklabels=[f"d={d}" for d in DIMS], ylabel="episode reward R",
                title="evaluation reward, all seeds pooled")
    fig.tight_layout()
    return lines, data, fig


def reward_analysis(root, seeds, episodes, map_jobs):
    lines = ["## 4. Min against mean Master reward (§3.5.2)", "",
             "Training SR: the last 500 training episodes (stochastic policy); evaluation SR: "
             f"{episodes} deterministic episodes (seed 0). Both the recipe, 10,000 episodes.", "",
             "| Master reward | paper training SR | training SR | per seed | paper eval SR | eval SR | per seed |",
             "|---|---|---|---|---|---|---|"]
    data = {}
    for name, variant, paper in (("min (Eq. 8)", "recipe", {"train": "(1.00, Table 2)", "eval": "1.00"}),
                                 ("mean", "mean", PAPER_MEAN_SR)):
        outs = runs_of(root, variant, seeds)
        train_sr = [np.mean([int(r["success"]) for r in read_episodes(f"{o}/episodes.csv")][-500:]) for o in outs]
        eval_sr = [x["trained"]["success_rate"] for x in map_jobs(eval_job, [(o, episodes, ["trained"]) for o in outs])]
        data[variant] = {"train_sr": train_sr, "eval_sr": eval_sr}
        lines.append(f"| {name} | {paper['train']} | {mean_ci(train_sr)} | {', '.join(f'{v:.2f}' for v in train_sr)} | "
                     f"{paper['eval']} | {mean_ci(eval_sr)} | {', '.join(f'{v:.2f}' for v in eval_sr)} |")
    return lines, data, None


def dynamics_analysis(groups):
    counts = ", ".join(f"{label}: {len(outs)} seeds" for label, outs in groups.items())
    return ["## 5. Training dynamics (Fig. 3)", "",
            f"Every training episode (Phase 1 and 2) in order, moving average 20, the mean over seeds and a 95% band "
            f"({counts}). The paper's configuration stops at 1,800 episodes (Phase 1's 900-episode budget, never "
            "converged, then 900)."], {}, plot_dynamics(groups)


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m research.analyses")
    parser.add_argument("--only", nargs="+", choices=ANALYSES, default=ANALYSES, help="which analyses")
    parser.add_argument("--seeds", type=number(int, SEEDS), nargs="+", default=[42, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=number(int, "[10, inf)"), default=400,
                        help="evaluation episodes per run and condition")
    parser.add_argument("--jobs", type=number(int, "[1, inf)"), default=2, help="parallel processes")
    parser.add_argument("--root", default="runs/analyses", help="where the run folders go")
    parser.add_argument("--no-train", action="store_true", help="only use the runs that exist")
    parser.add_argument("--results", default="results", help="where analyses.md and figures/ go")
    add_ray_argument(parser)
    args = parser.parse_args(argv)
    check_folder(args.results, "--results")      # before hours of work, not after
    needed = {"master": ["recipe", "paper"], "pca": ["recipe", "paper"], "dim": [f"d{d}" for d in DIMS],
              "reward": ["recipe", "mean"], "dynamics": ["recipe", "paper"]}
    variants = list(dict.fromkeys(v for a in args.only for v in needed[a]))
    with job_pool(args.jobs, args.ray) as map_jobs:
        if not args.no_train:
            map_jobs(train_run, [(v, s, f"{args.root}/{v}-seed{s}") for v in variants for s in args.seeds])
        missing = [v for v in variants if not runs_of(args.root, v, args.seeds)]
        if missing:
            parser.error(f"no finished runs of {', '.join(missing)} under {args.root} (run without --no-train)")
        groups = {"recipe": runs_of(args.root, "recipe", args.seeds),
                  "paper's configuration": runs_of(args.root, "paper", args.seeds)}
        lines = ["# The paper's analyses over seeds", "",
                 f"`python -m research.analyses --only {' '.join(args.only)} --seeds {' '.join(map(str, args.seeds))} "
                 f"--episodes {args.episodes}`. Paper numbers are one seed; ours are the mean ± 95% CI over seeds, "
                 "then every seed. The write-up is in docs/analyses.md.", ""]
        data = {}
        os.makedirs(f"{args.results}/figures", exist_ok=True)
        for name in args.only:
            if name == "master":
                part, data[name], fig = master_analysis(groups, args.episodes, map_jobs)
            elif name == "pca":
                part, data[name], fig = pca_analysis(groups, args.episodes, map_jobs)
            elif name == "dim":
                part, data[name], fig = dim_analysis(args.root, args.seeds, args.episodes, map_jobs)
            elif name == "reward":
                part, data[name], fig = reward_analysis(args.root, args.seeds, args.episodes, map_jobs)
            else:
                part, data[name], fig = dynamics_analysis(groups)
            lines += part + [""]
            if fig is not None:
                fig.savefig(f"{args.results}/figures/analysis_{name}.png", dpi=90)
                pyplot().close(fig)
                lines += [f"![{name}](figures/analysis_{name}.png)", ""]
    for analysis in data.get("pca", {}).values():      # the projections are for the figure only
        for r in analysis:
            r.pop("projection"), r.pop("danger")
    with open(f"{args.results}/analyses.md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(f"{args.results}/analyses.json", "w") as f:
        json.dump({**data, "made_by": provenance()}, f, indent=1, default=str)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
