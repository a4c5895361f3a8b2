"""Evaluate a trained run deterministically: the metrics of §4.4 and Table 2's rows.

    python evaluate.py RUN_DIR                 # 100 episodes, uniform over the 72, seed 0
    python evaluate.py RUN_DIR --learners 5    # the zero-shot test of §5.3: every vehicle learns
    python evaluate.py RUN_DIR --proto zero    # the Master ablation of §5.2.1 (Eqs. 9-11)
    python evaluate.py RUN_DIR --scenarios splits/test.json --each   # each configuration once
    python evaluate.py RUN_DIR --sim vector    # the same episodes, in lockstep on the vector env
    python evaluate.py --rule                  # the rule-based reference policy (not MAPS)
    python evaluate.py --planner               # the privileged planner (not MAPS)

Deterministic (§4.2.4): the Master's mean z and the Workers' argmax action. Metrics (§4.4): SR,
the share of episodes in which every learner crossed with no collision; CR = 1 - SR (time-outs
fail too); collisions; R, the mean episode reward (Eq. 7 summed over learners and steps); ATT,
the mean steps to cross of the learners that crossed. A baseline's run folder (baselines/), the
rule policy and the planner (tools/) are loaded only when asked for.
"""
import argparse
import dataclasses
import json
import math
import os
import sys

import numpy as np
import torch

import env as E
import scenarios as S
import train as T
from maps import proto_plan
from train import V       # vector_env, or None where it is absent

PRETRAINED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "pretrained")   # committed
ALGOS = ("maps", "qmixwd", "vn-maddpg")      # config.json's "algo": the method that trained a run


def maps_policy(master, worker, proto="trained", rng=None, use_master=True):
    """policy(obs, env) -> actions: deterministic MAPS with z of Eq. 9 (trained: the Master's
    mean), Eq. 10 (random: U(-1, 1)^d from `rng`, each step) or Eq. 11 (zero); use_master=False
    is a --no-master run (its z was zero throughout). Takes R episodes' observations at once too."""
    def policy(obs, env):
        z = proto_plan(master, torch.as_tensor(obs["master"]), use_master and proto != "zero").detach()   # (d,), (R, d)
        if proto == "random":
            z = torch.as_tensor(rng.uniform(-1.0, 1.0, z.shape), dtype=torch.float32)
        actions, _, _ = worker.act(worker.observe(obs["workers"], z[..., None, :], obs["master"][..., None, :]),
                                   deterministic=True)
        return actions.numpy()
    return policy


def run_algo(run_dir):
    """The method that trained a run folder: config.json's "algo" (none, or no config.json: MAPS)."""
    try:
        with open(os.path.join(run_dir, "config.json")) as f:
            algo = json.load(f).get("algo", "maps")
    except (OSError, ValueError, AttributeError):
        return "maps"
    if not isinstance(algo, str) or algo not in ALGOS:
        T.fail(f"{run_dir}: unknown algo {algo!r} in config.json")
    return algo


def load_run(run_dir):
    """(config dict, Master, Worker) of a MAPS run folder rebuilt from its checkpoint alone, in
    eval mode: the paper's networks, or research/networks.py's for a run with research settings."""
    state = T.load_checkpoint(run_dir, needs=("learners", "proto_dim"), config=None)
    make_networks = T.make_networks
    if set(state["config"]) - {f.name for f in dataclasses.fields(T.Config)}:
        from research.networks import make_networks
    else:             # the paper's: its config checked too
        state = T.load_checkpoint(run_dir, needs=("learners", "proto_dim"))
    with T.checkpoint_fits(run_dir):
        master, worker = make_networks(state["config"])
        master.load_state_dict(state["master"])
        worker.load_state_dict(state["worker"])
    return state["config"], master.eval(), worker.eval()


def env_classes(cfg):
    """(highway-env class, vector env class) that observe as a run's config did: env.py's and
    vector_env.py's, or research's for a run that observed routes (--route-obs: research/routes.py)
    or tokens for a set Master (--master-arch set: research/set_master.py)."""
    if cfg.get("route_obs", False):
        from research.routes import ENVS
        return ENVS
    if cfg.get("master_arch", "concat") == "set":
        from research.set_master import ENVS
        return ENVS
    return E.IntersectionEnv, V and V.VectorIntersectionEnv


def make_env(cfg, scenarios, learners=None):
    """The env a run's policy plays on, observed as the run was: `learners` learners, or the run's."""
    return env_classes(cfg)[0](scenarios, learners or cfg["learners"])


def load_policy(run_dir, proto="trained", seed=0):
    """(config, deterministic policy) of any run folder: MAPS with z as `proto` (random z from a
    generator seeded `seed`), or a baseline's greedy policy."""
    algo = run_algo(run_dir)
    if algo != "maps":
        if proto != "trained":
            T.fail(f"--proto {proto}: {algo} has no proto-plan")
        if algo == "qmixwd":
            from baselines import qmixwd as method
        else:
            from baselines import vn_maddpg as method
        return method.load_policy(run_dir)
    cfg, master, worker = load_run(run_dir)
    return cfg, maps_policy(master, worker, proto, np.random.default_rng(seed), cfg.get("master", True))


def play_episodes(env, policy, episodes, seed, each=False):
    """Yield the last info of each of `episodes` episodes, configurations drawn uniformly with
    `seed` (or, each=True, every one of env's once, in order), played on highway-env; while an
    episode's info is out, env still holds its vehicles as they ended (env.cars)."""
    for n in range(len(env.scenarios) if each else episodes):   # uniform draws: one seeded stream
        obs, info = env.reset(options={"scenario": env.scenarios[n]}) if each else env.reset(seed=seed if n == 0 else None)
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy(obs, env))
        yield info


def evaluate(env, policy, episodes, seed, each=False):
    """The §4.4 metrics of play_episodes(env, policy, episodes, seed, each)."""
    return summarize(list(play_episodes(env, policy, episodes, seed, each)), env.n_learners)


def evaluate_vector(env, policy, episodes, seed, each=False, batched=None, venv_class=None):
    """evaluate() played at once on the vector env (or `venv_class`, env's twin: env_classes): the
    same configurations in the same order, the same per-row policy calls (vector_env.row_by_row),
    so the same metrics. batched: policy(obs, venv) -> (B, k) for all running rows at once (the
    planner's batched search: the same actions)."""
    draws = {} if each else {"draws": episodes, "seed": seed}
    info = V.play(env.scenarios, env.n_learners, batched or V.row_by_row(policy), **draws, venv_class=venv_class,
                  master_reward=env.master_reward)
    return summarize([{key: value[b] for key, value in info.items()} for b in range(len(info["steps"]))],
                     env.n_learners)


def summarize(finals, learners):
    """The §4.4 metrics of episodes from their last infos."""
    rows = [E.episode_stats(info) for info in finals]
    travel = [t for info in finals for t in info["travel_time"][info["arrived"]].tolist()]
    episodes, successes = len(rows), sum(r["success"] for r in rows)
    return {"episodes": episodes, "learners": learners, "success_rate": successes / episodes,
            "collision_rate": 1 - successes / episodes, "collisions": sum(r["collision"] for r in rows),
            "timeouts": sum(not r["success"] and not r["collision"] for r in rows),
            "mean_reward": float(np.mean([r["reward"] for r in rows])),
            "episode_rewards": [r["reward"] for r in rows],
            "avg_travel_time": float(np.mean(travel)) if travel else float("nan")}


def format_table(name, m):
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
    why = ("the file name must end in .gif" if not path.lower().endswith(".gif") else f"no folder {folder}"
           if not os.path.isdir(folder) else "cannot write a folder" if os.path.isdir(path) else
           f"cannot write into {folder}" if not os.access(folder, os.W_OK | os.X_OK) else None)
    if why:
        T.fail(f"--gif {path}: {why}")


def read_scenarios(path):
    """--scenarios FILE, each configuration marking at least one learner: one error line otherwise."""
    try:
        scenarios = S.load_scenarios(path)
    except (S.ScenarioError, UnicodeDecodeError) as e:
        T.fail(str(e) if isinstance(e, S.ScenarioError) else f"{path}: cannot read scenarios: not UTF-8 text")
    unmarked = [s.name for s in scenarios if not any(v.learner for v in s.vehicles)]
    if unmarked:     # select_learners would promote background vehicles without a word
        T.fail(f"{path}: scenario {unmarked[0]!r} marks no vehicle as a learner")
    return scenarios


@T.entry_point
def main(argv=None):
    parser = T.Parser(description=__doc__.split("\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add = parser.add_argument
    add("run_dir", nargs="?", default=PRETRAINED, help="run folder with checkpoint.pt")
    add("--episodes", type=T.number(int, "[1, inf)"), default=argparse.SUPPRESS,
        help="evaluation episodes, drawn uniformly (§4.2.4; default: 100)")
    add("--seed", type=T.number(int, T.SEEDS), default=0, help="seed of the scenario draws")
    add("--learners", type=T.number(int, f"[1, {E.N_MAX}]"), default=None,
        help="learning vehicles (default: the run's; 5 = zero-shot test of §5.3)")
    add("--scenarios", metavar="FILE", help="scenario JSON file instead of the 72 configurations")
    add("--each", action="store_true", help="play every configuration once, in file order, instead of --episodes draws")
    add("--proto", choices=["trained", "random", "zero"], default="trained", help="z at inference (§5.2.1, Eqs. 9-11)")
    reference = parser.add_mutually_exclusive_group()
    reference.add_argument("--rule", action="store_true", help="evaluate the rule-based reference policy instead")
    reference.add_argument("--planner", action="store_true", help="evaluate the privileged planner (tools/) instead")
    add("--gif", metavar="PATH", help="also render the first evaluation episode to a GIF")
    add("--json", action="store_true", help="print one JSON object instead of the table")
    add("--sim", choices=["highway", "vector"], default="highway", help="play the episodes on highway-env one by "
        "one, or all at once on the vector env (vector_env.py: the same numbers, checked at start-up)")
    args = parser.parse_args(argv)
    args.episodes = getattr(args, "episodes", None)      # not given: 100 draws, or --each's one per configuration
    if args.each and args.episodes is not None:
        parser.error("--each plays every configuration once: drop --episodes")
    if args.gif:
        check_gif(args.gif)
    if args.sim == "vector" and args.proto == "random":
        T.fail("--sim vector: --proto random draws z in episode order, one episode after another; use --sim highway")
    scenarios = read_scenarios(args.scenarios) if args.scenarios else S.configurations()
    torch.set_num_threads(1)

    if args.sim == "vector" and V is None:
        T.fail("--sim vector plays on vector_env.py, which is not here; use --sim highway")
    batched, cfg = None, {}  # batched: --sim vector's actions of all rows at once (default: row by row)
    if args.rule:            # it reads highway-env's vehicles: on the vector env, each row's highway-env view
        from tools.rule import rule_policy as policy
        name, learners = "rule-based reference", args.learners or 3
        batched = V and V.row_by_row(policy, V.highway_view)
    elif args.planner:       # on the vector env, every row's search in one batch
        from tools import planner
        name, learners, policy, batched = "privileged planner", args.learners or 3, planner.planner_policy, \
            V and planner.vector_policy()
    else:
        cfg, policy = load_policy(args.run_dir, args.proto, args.seed)
        run, algo = os.path.basename(os.path.normpath(args.run_dir)), cfg.get("algo", "maps")
        name = f"MAPS ({run}, z {args.proto})" if algo == "maps" else f"{algo} ({run})"
        if algo == "maps" and args.proto == "trained" and not cfg.get("master", True):
            name = name.replace("z trained", "no Master: z zero")
        learners = args.learners or cfg["learners"]
    if any(len(s.vehicles) < learners for s in scenarios):
        given = "--learners" if args.learners else "the rule's default" if args.rule else "the run's"
        T.fail(f"{learners} learners ({given}): some scenarios have fewer vehicles")
    envs = env_classes(cfg)
    env = make_env(cfg, scenarios, learners)
    with torch.no_grad():
        vector = args.sim == "vector" and V.check_against_highway(scenarios, learners, envs=envs)
        if args.sim == "vector" and not vector:
            print("evaluating on highway-env instead", file=sys.stderr)
        if vector:
            metrics = evaluate_vector(env, policy, args.episodes or 100, args.seed, args.each, batched, envs[1])
        else:
            metrics = evaluate(env, policy, args.episodes or 100, args.seed, args.each)
        if args.gif:
            first = {"scenario": scenarios[0]} if args.each else {"seed": args.seed}
            E.record_episode(make_env(cfg, scenarios, learners), policy, args.gif, **first)
    print(as_json(metrics) if args.json else format_table(name, metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main())
