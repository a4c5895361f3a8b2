"""Evaluate a trained MAPS run deterministically: the metrics of §4.4 and Table 2's MAPS row.

    python evaluate.py RUN_DIR                 # 100 episodes, uniform over the 72, seed 0
    python evaluate.py RUN_DIR --learners 5    # the zero-shot test of §5.3: every vehicle learns
    python evaluate.py RUN_DIR --proto zero    # the Master ablation of §5.2.1 (Eqs. 9-11)
    python evaluate.py --rule                  # the rule-based reference policy (not MAPS)
    python evaluate.py runs/baselines/qmixwd-seed42   # a baseline's run folder (issue 6), alike

Deterministic (§4.2.4): the Master's mean z (its tanh output) and the Workers' argmax action.
Metrics (§4.4): SR, the share of episodes in which every learner crossed with no collision;
CR = 1 - SR (failures include time-outs); collisions, the episodes with a collision; R, the mean
cumulative episode reward (sum over learners and steps of Eq. 7); ATT, the mean travel time in
steps of the learners that crossed.
"""
import argparse
import importlib
import json
import os
import sys

import numpy as np
import torch

import env as E
import scenarios as S
from maps import proto_plan, worker_obs
from runfolder import load_run

PRETRAINED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "pretrained")   # committed


def maps_policy(master, worker, proto="trained", rng=None, use_master=True):
    """policy(obs, env) -> actions: deterministic MAPS, with z as in Eq. 9 (trained: the
    Master's mean), Eq. 10 (random: U(-1, 1)^d, drawn each step from `rng`) or Eq. 11 (zero).
    use_master=False is a run trained without a Master (--no-master): z = 0 throughout training,
    so its trained z is zero too."""
    def policy(obs, env):
        z = proto_plan(master, torch.as_tensor(obs["master"]), use_master and proto != "zero").detach()   # (d,)
        if proto == "random":
            z = torch.as_tensor(rng.uniform(-1.0, 1.0, z.shape), dtype=torch.float32)
        s_m = obs["master"] if worker.central_value else None     # its value reads s^M (--central-value)
        actions, _, _ = worker.act(worker_obs(obs["workers"], z, s_m), deterministic=True)
        return actions.numpy()
    return policy


BASELINES = {"qmixwd": "baselines.qmixwd", "vn-maddpg": "baselines.vn_maddpg"}   # config.json's "algo"


def run_algo(run_dir):
    """The method that trained a run folder: config.json's "algo"; MAPS when it names none (or
    when there is no readable config.json: load_run then says what is wrong)."""
    try:
        with open(os.path.join(run_dir, "config.json")) as f:
            algo = json.load(f).get("algo", "maps")
    except (OSError, ValueError, AttributeError):
        return "maps"
    if algo != "maps" and algo not in BASELINES:
        raise SystemExit(f"error: {run_dir}: unknown algo {algo!r} in config.json")
    return algo


def load_policy(run_dir, proto="trained", seed=0):
    """(config, deterministic policy) of any run folder: MAPS with z as `proto` (random z drawn
    from a generator seeded `seed`), or a baseline's greedy policy."""
    algo = run_algo(run_dir)
    if algo != "maps":
        if proto != "trained":
            raise SystemExit(f"error: --proto {proto}: {algo} has no proto-plan")
        return importlib.import_module(BASELINES[algo]).load_policy(run_dir)
    cfg, master, worker = load_run(run_dir)
    return cfg, maps_policy(master, worker, proto, np.random.default_rng(seed), cfg.get("master", True))


def evaluate(env, policy, episodes, seed):
    """Run `episodes` episodes, scenarios drawn uniformly with `seed`; returns the §4.4 metrics."""
    rows, travel = [], []
    for n in range(episodes):
        obs, info = env.reset(seed=seed if n == 0 else None)   # one seeded stream of draws
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, env))
            done = terminated or truncated
        rows.append(E.episode_stats(info))
        travel.extend(info["travel_time"][info["arrived"]].tolist())
    successes = sum(r["success"] for r in rows)
    return {"episodes": episodes, "learners": env.n_learners, "success_rate": successes / episodes,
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


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("run_dir", nargs="?", default=PRETRAINED, help="run folder with checkpoint.pt")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes (§4.2.4)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenario draws")
    parser.add_argument("--learners", type=int, default=None,
                        help="learning vehicles (default: the run's; 5 = zero-shot test of §5.3)")
    parser.add_argument("--scenarios", metavar="FILE", help="scenario JSON file instead of the 72 configurations")
    parser.add_argument("--proto", choices=["trained", "random", "zero"], default="trained",
                        help="proto-plan at inference (§5.2.1, Eqs. 9-11)")
    parser.add_argument("--rule", action="store_true", help="evaluate the rule-based reference policy instead")
    parser.add_argument("--gif", metavar="PATH", help="also render the first evaluation episode to a GIF")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args(argv)
    if args.episodes <= 0:
        parser.error("--episodes must be > 0")
    if args.learners is not None and not 1 <= args.learners <= E.N_MAX:
        parser.error(f"--learners must be in 1..{E.N_MAX}")
    try:
        scenarios = S.load_scenarios(args.scenarios) if args.scenarios else S.configurations()
    except S.ScenarioError as e:
        parser.error(str(e))
    torch.set_num_threads(1)

    if args.rule:
        name, learners, policy = "rule-based reference", args.learners or 3, S.rule_policy
    else:
        cfg, policy = load_policy(args.run_dir, args.proto, args.seed)
        run = os.path.basename(os.path.normpath(args.run_dir))
        algo = cfg.get("algo", "maps")
        name = f"MAPS ({run}, z {args.proto})" if algo == "maps" else f"{algo} ({run})"
        if algo == "maps" and args.proto == "trained" and not cfg.get("master", True):
            name = name.replace("z trained", "no Master: z zero")
        learners = args.learners or cfg["learners"]
    if any(len(s.vehicles) < learners for s in scenarios):
        parser.error(f"--learners {learners}: some scenarios have fewer vehicles")
    env = E.IntersectionEnv(scenarios, learners)
    with torch.no_grad():
        metrics = evaluate(env, policy, args.episodes, args.seed)
        if args.gif:
            E.record_episode(E.IntersectionEnv(scenarios, learners), policy, args.gif, seed=args.seed)
    print(json.dumps(metrics) if args.json else format_table(name, metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main())
