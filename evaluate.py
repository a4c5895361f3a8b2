"""Evaluate a trained MAPS run deterministically: the metrics of §4.4 and Table 2's MAPS row.

    python evaluate.py RUN_DIR                 # 100 episodes, uniform over the 72, seed 0
    python evaluate.py RUN_DIR --learners 5    # the zero-shot test of §5.3: every vehicle learns
    python evaluate.py RUN_DIR --proto zero    # the Master ablation of §5.2.1 (Eqs. 9-11)
    python evaluate.py --rule                  # the rule-based reference policy (not MAPS)
    python evaluate.py --planner               # the privileged planner (planner.py; not MAPS)
    python evaluate.py runs/baselines/qmixwd-seed42   # a baseline's run folder, alike
    python evaluate.py RUN_DIR --scenarios splits/test.json --each   # unseen configurations:
                                               # each of the 200 of the test split once, in file order
    python evaluate.py RUN_DIR --sim vector    # the same metrics, the episodes played in lockstep as
                                               # arrays (vector_env.py), bit-identical to highway-env

Episodes: by default `--episodes` draws uniform over the configurations (the 72, or a --scenarios
file) with `--seed`, the paper's protocol (§4.2.4); --each instead plays every configuration once,
in order, so a split is measured on all of it and nothing twice (the generalization test).

Deterministic (§4.2.4): the Master's mean z (its tanh output) and the Workers' argmax action.
Metrics (§4.4): SR, the share of episodes in which every learner crossed with no collision;
CR = 1 - SR (failures include time-outs); collisions, the episodes with a collision; R, the mean
cumulative episode reward (sum over learners and steps of Eq. 7); ATT, the mean travel time in
steps of the learners that crossed.
"""
import argparse
import importlib
import json
import math
import os
import sys

import numpy as np
import torch

import env as E
import planner
import scenarios as S
import vector_env as V
from cli import SEEDS, Parser, entry_point, fail, number
from maps import proto_plan
from runfolder import METHODS, load_run, make_env

PRETRAINED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "pretrained")   # committed


def maps_policy(master, worker, proto="trained", rng=None, use_master=True):
    """policy(obs, env) -> actions: deterministic MAPS, with z as in Eq. 9 (trained: the
    Master's mean), Eq. 10 (random: U(-1, 1)^d, drawn each step from `rng`) or Eq. 11 (zero).
    use_master=False is a run trained without a Master (--no-master): z = 0 throughout training,
    so its trained z is zero too. It also takes R episodes' observations at once, (R, ...) ->
    (R, k), their forward passes batched (research/imitate.py)."""
    def policy(obs, env):
        z = proto_plan(master, torch.as_tensor(obs["master"]), use_master and proto != "zero").detach()   # (d,), (R, d)
        if proto == "random":
            z = torch.as_tensor(rng.uniform(-1.0, 1.0, z.shape), dtype=torch.float32)
        actions, _, _ = worker.act(worker.observe(obs["workers"], z[..., None, :], obs["master"][..., None, :]),
                                   deterministic=True)
        return actions.numpy()
    return policy


def run_algo(run_dir):
    """The method that trained a run folder: config.json's "algo"; MAPS when it names none (or
    when there is no readable config.json: load_run then says what is wrong)."""
    try:
        with open(os.path.join(run_dir, "config.json")) as f:
            algo = json.load(f).get("algo", "maps")
    except (OSError, ValueError, AttributeError):
        return "maps"
    if not isinstance(algo, str) or algo not in METHODS:
        fail(f"{run_dir}: unknown algo {algo!r} in config.json")
    return algo


def load_policy(run_dir, proto="trained", seed=0):
    """(config, deterministic policy) of any run folder: MAPS with z as `proto` (random z drawn
    from a generator seeded `seed`), or a baseline's greedy policy."""
    algo = run_algo(run_dir)
    if algo != "maps":
        if proto != "trained":
            fail(f"--proto {proto}: {algo} has no proto-plan")
        return importlib.import_module(METHODS[algo]).load_policy(run_dir)
    cfg, master, worker = load_run(run_dir)
    return cfg, maps_policy(master, worker, proto, np.random.default_rng(seed), cfg.get("master", True))


def evaluate(env, policy, episodes, seed, each=False):
    """Run `episodes` episodes, scenarios drawn uniformly with `seed`, or with each=True every
    scenario of env once, in order (`episodes` and `seed` unused); returns the §4.4 metrics."""
    finals = []
    episodes = len(env.scenarios) if each else episodes
    for n in range(episodes):
        if each:
            obs, info = env.reset(options={"scenario": env.scenarios[n]})
        else:
            obs, info = env.reset(seed=seed if n == 0 else None)   # one seeded stream of draws
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, env))
            done = terminated or truncated
        finals.append(info)
    return summarize(finals, env.n_learners)


def evaluate_vector(env, policy, episodes, seed, each=False, batched=None):
    """evaluate() with the episodes played at once in lockstep on the vector env (vector_env.py):
    the same scenarios in the same order (env's list; drawn as env.reset(seed) draws them, or
    each once), the same per-row policy calls (vector_env.row_by_row), so the same metrics.
    batched: policy(obs, venv) -> (B, k) for all the running rows at once, in place of policy row
    by row (the planner's batched search, planner.vector_policy: the same actions)."""
    kwargs = {"master_reward": env.master_reward, "route_obs": env.route_obs}
    batched = batched or V.row_by_row(policy)
    if each:
        info = V.play(env.scenarios, env.n_learners, batched, **kwargs)
    else:
        info = V.play(env.scenarios, env.n_learners, batched, draws=episodes, seed=seed, **kwargs)
    finals = [{key: value[b] for key, value in info.items()} for b in range(len(info["steps"]))]
    return summarize(finals, env.n_learners)


def summarize(finals, learners):
    """The §4.4 metrics of episodes from their last infos (module docstring)."""
    rows = [E.episode_stats(info) for info in finals]
    travel = [t for info in finals for t in info["travel_time"][info["arrived"]].tolist()]
    episodes = len(rows)
    successes = sum(r["success"] for r in rows)
    return {"episodes": episodes, "learners": learners, "success_rate": successes / episodes,
            "collision_rate": 1 - successes / episodes, "collisions": sum(r["collision"] for r in rows),
            "timeouts": sum(not r["success"] and not r["collision"] for r in rows),
            "mean_reward": float(np.mean([r["reward"] for r in rows])),
            "episode_rewards": [r["reward"] for r in rows],
            "avg_travel_time": float(np.mean(travel)) if travel else float("nan")}


def format_table(name, m):
    """A Table-2-style row."""
    head = f"{'policy':28} {'episodes':>8} {'SR':>6} {'CR':>6} {'collisions':>10} {'timeouts':>8} {'R':>8} {'ATT':>6}"
    row = (f"{name:28} {m['episodes']:8d} {m['success_rate']:6.1%} {m['collision_rate']:6.1%} "
           f"{m['collisions']:10d} {m['timeouts']:8d} {m['mean_reward']:8.1f} {m['avg_travel_time']:6.2f}")
    return f"{head}\n{row}"


def as_json(metrics):
    """One JSON object; a metric that is not a number (no learner crossed: ATT is NaN) is null."""
    return json.dumps({k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in metrics.items()})


def check_gif(path):
    """--gif PATH, checked before any episode is played: a .gif file in a writable folder."""
    folder = os.path.dirname(path) or "."
    if not path.lower().endswith(".gif"):
        fail(f"--gif {path}: the file name must end in .gif")
    if not os.path.isdir(folder):
        fail(f"--gif {path}: no folder {folder}")
    if os.path.isdir(path) or not os.access(folder, os.W_OK | os.X_OK):
        fail(f"--gif {path}: cannot write {'a folder' if os.path.isdir(path) else 'into ' + folder}")


def read_scenarios(path):
    """--scenarios FILE (scenarios.load_scenarios), each scenario marking at least one learner:
    one error line otherwise."""
    try:
        scenarios = S.load_scenarios(path)
    except S.ScenarioError as e:
        fail(str(e))
    except UnicodeDecodeError:
        fail(f"{path}: cannot read scenarios: not UTF-8 text")
    unmarked = [s.name for s in scenarios if not any(v.learner for v in s.vehicles)]
    if unmarked:     # select_learners would promote background vehicles without a word
        fail(f"{path}: scenario {unmarked[0]!r} marks no vehicle as a learner")
    return scenarios


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("run_dir", nargs="?", default=PRETRAINED, help="run folder with checkpoint.pt")
    parser.add_argument("--episodes", type=number(int, "[1, inf)"), default=argparse.SUPPRESS,
                        help="evaluation episodes, drawn uniformly (§4.2.4; default: 100)")
    parser.add_argument("--seed", type=number(int, SEEDS), default=0, help="seed of the scenario draws")
    parser.add_argument("--learners", type=number(int, f"[1, {E.N_MAX}]"), default=None,
                        help="learning vehicles (default: the run's; 5 = zero-shot test of §5.3)")
    parser.add_argument("--scenarios", metavar="FILE", help="scenario JSON file instead of the 72 configurations")
    parser.add_argument("--each", action="store_true",
                        help="play every configuration once, in file order, instead of --episodes uniform draws")
    parser.add_argument("--proto", choices=["trained", "random", "zero"], default="trained",
                        help="proto-plan at inference (§5.2.1, Eqs. 9-11)")
    reference = parser.add_mutually_exclusive_group()
    reference.add_argument("--rule", action="store_true", help="evaluate the rule-based reference policy instead")
    reference.add_argument("--planner", action="store_true",
                           help="evaluate the privileged receding-horizon planner (planner.py) instead")
    parser.add_argument("--gif", metavar="PATH", help="also render the first evaluation episode to a GIF")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--sim", choices=["highway", "vector"], default="highway",
                        help="play the episodes on highway-env one by one, or all at once on the vector env "
                             "(vector_env.py: the same numbers, checked against highway-env at start-up)")
    args = parser.parse_args(argv)
    args.episodes = getattr(args, "episodes", None)      # not given: 100 draws, or --each's one per configuration
    if args.each and args.episodes is not None:
        parser.error("--each plays every configuration once: drop --episodes")
    if args.gif:
        check_gif(args.gif)
    if args.sim == "vector" and args.proto == "random":
        fail("--sim vector: --proto random draws z in episode order, one episode after another; use --sim highway")
    scenarios = read_scenarios(args.scenarios) if args.scenarios else S.configurations()
    torch.set_num_threads(1)

    batched = None          # --sim vector: the rows' actions at once (default: policy row by row)
    if args.rule:           # it reads highway-env's vehicles: on the vector env, each row's highway-env view
        name, learners, policy, cfg = "rule-based reference", args.learners or 3, S.rule_policy, {}
        batched = V.row_by_row(S.rule_policy, V.highway_view)
    elif args.planner:      # on the vector env, every row's search in one batch
        name, learners, policy, cfg = "privileged planner", args.learners or 3, planner.planner_policy, {}
        batched = planner.vector_policy()
    else:
        cfg, policy = load_policy(args.run_dir, args.proto, args.seed)
        run = os.path.basename(os.path.normpath(args.run_dir))
        algo = cfg.get("algo", "maps")
        name = f"MAPS ({run}, z {args.proto})" if algo == "maps" else f"{algo} ({run})"
        if algo == "maps" and args.proto == "trained" and not cfg.get("master", True):
            name = name.replace("z trained", "no Master: z zero")
        learners = args.learners or cfg["learners"]
    if any(len(s.vehicles) < learners for s in scenarios):
        given = "--learners" if args.learners else "the rule's default" if args.rule else "the run's"
        fail(f"{learners} learners ({given}): some scenarios have fewer vehicles")
    env = make_env(cfg, scenarios, learners)          # observed as the run was (--route-obs)
    with torch.no_grad():
        vector = args.sim == "vector" and V.check_against_highway(scenarios, learners, route_obs=env.route_obs)
        if args.sim == "vector" and not vector:
            print("evaluating on highway-env instead", file=sys.stderr)
        if vector:
            metrics = evaluate_vector(env, policy, args.episodes or 100, args.seed, args.each, batched)
        else:
            metrics = evaluate(env, policy, args.episodes or 100, args.seed, args.each)
        if args.gif:
            first = {"scenario": scenarios[0]} if args.each else {"seed": args.seed}
            E.record_episode(make_env(cfg, scenarios, learners), policy, args.gif, **first)
    print(as_json(metrics) if args.json else format_table(name, metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main())
