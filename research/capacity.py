"""The capacity check of the ceiling study: how well can MAPS's networks fit the margin planner's decisions?

    python -m research.capacity                                   # every model of MODELS, seed 42
    python -m research.capacity --episodes 1024 --steps 2000 --models paper wide    # a quick look
    python -m research.capacity --episodes 32768 --models paper sees-all-route-wide \
        --report capacity-more-data                               # four times the configurations
    python -m research.capacity --episodes 16384 --steps 40000 --models paper --report capacity-16k

The DAgger copies of docs/ceiling.md stay far from their teacher on unseen configurations, and
their fit is flat long before the end of a run. That is the teacher (its decisions may be too
sharp a function of the state, or depend on what the observation does not hold: every vehicle's
route) or the networks (their width, the proto-plan's d, the Worker's view). This check asks it
without RL, without DAgger and without a moving dataset. The margin planner (the DAgger runs'
teacher, planner.MARGIN) drives EPISODES fresh configurations (research.train.fresh_configurations,
the test split refused) and labels every decision of every learner on the road
(research.imitate.play_and_label, the teacher driving: behaviour cloning's states); then each
model of MODELS is fitted to those labels alone, by the imitation's cross-entropy through z
(research.imitate.imitation_loss: the Master and the Worker end to end), Adam at the imitation's
step size, STEPS uniform minibatches of research.imitate.IMITATE_BATCH. Each fitted model is
measured four ways:

    label accuracy on its training labels           can it represent the decisions (the fit)?
    ... on HELD_OUT other fresh configurations      does the fit carry over to unseen ones?
        (the episodes numbered after the fit's)
    ... on the test split's states                  ... to unseen ones that need coordination
                                                    (labelled, the planner driving; never fitted)
    SR driving by itself on the 72 and the test     what a copy that accurate does in closed loop
    split (deterministic, 3 learners)               (behaviour cloning: its errors compound)

If the widest model that sees everything the planner knows fits and predicts the held-out labels
and the paper's does not, the networks bound the copy; if none predicts them, the teacher is not
learnable from this many configurations (more of them, --episodes, tells which). The labels are
kept in --cache (runs/capacity) and read back by a later run on the same configurations, so a
longer fit or another model costs its fit only. Writes
results/capacity.md and .json (--report names another pair); `python -m research.tables` renders
docs/ceiling.md's tables from them. Constants are ours.
"""
import hashlib
import os
import re
import shlex
import sys
import time

import numpy as np
import torch

import env as E
import scenarios as S
import vector_env as V
from evaluate import maps_policy, summarize
from research import experiments as X
from research import scaling as Z
from research import train as research_train
from research.imitate import IMITATE_LR, TEACHERS, decisions, imitation_loss, minibatches, play_and_label
from research.networks import LeverMaster, LeverWorker
from research.routes import N_ROUTE_FEATURES, RouteVectorEnv, observed_features, observing
from tools import planner
from train import SEEDS, Parser, atomic_write, entry_point, fail, number

EPISODES = 8192      # fresh configurations the planner labels for the fit
HELD_OUT = 1024      # other fresh configurations, labelled for the held-out accuracy only
STEPS = 20_000       # minibatches of each fit
CURVE = 20           # points of each fit's accuracy curve (on a fixed sample of SAMPLE training labels)
SAMPLE = 20_000
LOCKSTEP = 256       # episodes labelled at once on the vector env
TEACHER = "planner-margin"
WIDE = (256, 256, 256)
MODELS = {   # name: (what it is, its options: proto_dim, master (z used?), sees_all, route, master/worker hidden)
    "paper": ("the paper's networks: Master 128-256-128, Worker 64-32-16-8 on its own state and z, d = 4", {}),
    "d16": ("the paper's networks, d = 16", {"proto_dim": 16}),
    "wide": ("wider: Master and Worker 256-256-256, d = 16", {"proto_dim": 16, "hidden": WIDE}),
    "no-master": ("the paper's Worker with z = 0: its own state alone", {"master": False}),
    "sees-all": ("the full view: the paper's Worker also reads s^M (every vehicle)", {"sees_all": True}),
    "sees-all-wide": ("the full view, wider (256-256-256, d = 16)", {"sees_all": True, "proto_dim": 16, "hidden": WIDE}),
    "sees-all-route-wide": ("all the planner knows: the full view and every vehicle's route, wider",
                            {"sees_all": True, "proto_dim": 16, "hidden": WIDE, "route": True}),
}


def label(scenarios):
    """The teacher driving one episode of each scenario, LOCKSTEP at a time: {"master": (N, 7 *
    N_MAX) s^M, "kinematics": (N, 7) the learner's own state, "label": (N,) the teacher's action},
    every vehicle's observation with its route (--route-obs; view drops it), and the teacher's
    success rate on them. The teacher and the env are deterministic: play draws nothing."""
    data, successes = {"master": [], "kinematics": [], "label": []}, []
    for start in range(0, len(scenarios), LOCKSTEP):
        group = scenarios[start:start + LOCKSTEP]
        venv = RouteVectorEnv(group, 3, len(group), autoreset_mode=V.AutoresetMode.DISABLED)
        for labelled, info in play_and_label(venv, group, TEACHERS[TEACHER]):
            for key in data:
                data[key].extend(labelled[key])
            successes.append(bool(info["success"]))
    return {key: np.array(value) for key, value in data.items()}, float(np.mean(successes))


def cached_label(scenarios, cache):
    """label(scenarios), with the CPU seconds it took, kept in `cache` (a folder; None: no cache)
    under a name hashed from the scenarios, the teacher and its margin, so a second fit of the
    same configurations skips the labelling (most of a run's time). Returns (data, success rate,
    CPU seconds of the labelling, whether it came from the cache)."""
    key = hashlib.sha256(repr((TEACHER, planner.MARGIN, list(scenarios))).encode()).hexdigest()[:16]
    path = cache and os.path.join(cache, f"labels-{key}.npz")
    if path and os.path.isfile(path):
        with np.load(path) as saved:
            return ({k: saved[k] for k in ("master", "kinematics", "label")}, float(saved["success_rate"]),
                    float(saved["cpu_seconds"]), True)
    start = time.process_time()
    data, success = label(scenarios)
    cpu = time.process_time() - start
    if path:
        os.makedirs(cache, exist_ok=True)
        atomic_write(path, lambda f: np.savez(f, **data, success_rate=success, cpu_seconds=cpu), binary=True)
    return data, success, cpu, False


def view(data, route):
    """(s^M, own state, labels) as tensors, each vehicle's 7 features (route) or the paper's 4
    ([x, y, vx, vy], the first 4 of the 7: Eqs. 2-4)."""
    m_obs, own = data["master"], data["kinematics"]
    if not route:
        m_obs = m_obs.reshape(len(m_obs), E.N_MAX, N_ROUTE_FEATURES)[..., :E.N_KINEMATICS].reshape(len(m_obs), -1)
        own = own[:, :E.N_KINEMATICS]
    return torch.as_tensor(m_obs), torch.as_tensor(own), torch.as_tensor(data["label"])


def make_model(options, seed):
    """(Master, Worker) of a model's options, initialized from torch's seed `seed`."""
    torch.manual_seed(seed)
    features, d = observed_features(options.get("route", False)), options.get("proto_dim", 4)
    hidden = options.get("hidden")
    master = LeverMaster(n_max=E.N_MAX, proto_dim=d, features=features, **({"hidden": hidden} if hidden else {}))
    worker = LeverWorker(proto_dim=d, features=features, n_max=E.N_MAX, sees_all=options.get("sees_all", False),
                         **({"hidden": hidden} if hidden else {}))
    return master, worker


def agreement(master, worker, data, use_master):
    """(accuracy, decelerate recall): the share of the labels the deterministic model (argmax of
    the Worker's logits) agrees with, and of the teacher's decelerate labels (the minority, the
    decisions that yield) it gets right."""
    m_obs, own, labels = data
    chosen = decisions(master, worker, m_obs, own, use_master)
    yields = labels == E.DECELERATE
    return (chosen == labels).float().mean().item(), (chosen[yields] == E.DECELERATE).float().mean().item()


def fit_model(master, worker, train, steps, seed, use_master):
    """Fit the policy nets to the labels (imitation_loss), `steps` uniform minibatches; returns
    the accuracy curve [(step, accuracy on a fixed sample of the training labels)]."""
    m_obs, own, labels = train
    generator = torch.Generator().manual_seed(seed)
    sample = torch.randperm(len(labels), generator=generator)[:SAMPLE]
    optimizer = torch.optim.Adam([*master.policy_net.parameters(), *worker.policy_net.parameters()], lr=IMITATE_LR)
    curve, every = [], max(1, steps // CURVE)
    for n, mb in enumerate(minibatches(len(labels), generator, steps), 1):
        loss = imitation_loss(master, worker, m_obs[mb], own[mb], labels[mb], use_master)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if n % every == 0 or n == steps:
            curve.append((n, agreement(master, worker, (m_obs[sample], own[sample], labels[sample]), use_master)[0]))
    return curve


def closed_loop(master, worker, use_master, route, scenarios, draws=None, seed=None):
    """The §4.4 metrics of the fitted model driving (deterministic, 3 learners) one episode of each
    scenario, or `draws` drawn uniformly with `seed` (evaluate.py's protocol), on the vector env."""
    info = V.play(scenarios, 3, maps_policy(master, worker, use_master=use_master), draws=draws, seed=seed,
                  venv_class=observing(route)[1])
    return X.brief(summarize([{key: value[b] for key, value in info.items()} for b in range(len(info["steps"]))], 3))


def capacity(models, seed, episodes, held_out, steps, eval_episodes, split, command, report="capacity", cache=None):
    """Label the fresh configurations, the held-out ones and the split's (or read their labels
    from `cache`: cached_label); fit and measure every model; write results/REPORT.md and .json."""
    refused = research_train.held_out_forms()
    fresh = research_train.fresh_configurations(seed, list(range(episodes + held_out)), refused)
    test = S.load_scenarios(split)
    labelled, teacher = {}, {}
    for name, scenarios in (("train", fresh[:episodes]), ("held_out", fresh[episodes:]), ("test", test)):
        labelled[name], success, cpu, cached = cached_label(scenarios, cache)
        teacher[name] = {"episodes": len(scenarios), "labels": len(labelled[name]["label"]), "success_rate": success,
                         "accelerate_share": float(np.mean(labelled[name]["label"] == E.ACCELERATE)),
                         "cpu_seconds": cpu, "cached": cached}
        print(f"labelled {name}: {teacher[name]}", flush=True)
    results = {}
    for name in models:
        options = MODELS[name][1]
        route, use_master = options.get("route", False), options.get("master", True)
        start = time.process_time()
        master, worker = make_model(options, seed)
        views = {key: view(data, route) for key, data in labelled.items()}
        curve = fit_model(master, worker, views["train"], steps, seed, use_master)
        agreed = {key: agreement(master, worker, v, use_master) for key, v in views.items()}
        results[name] = {
            "parameters": sum(p.numel() for net in (master.policy_net, worker.policy_net) for p in net.parameters()),
            "curve": curve, "accuracy": {key: a for key, (a, _) in agreed.items()},
            "decelerate_recall": {key: r for key, (_, r) in agreed.items()},
            "k3": closed_loop(master, worker, use_master, route, S.configurations(), eval_episodes, 0),
            "split": closed_loop(master, worker, use_master, route, test), "cpu_seconds": time.process_time() - start}
        print(f"{name}: {results[name]['accuracy']}, SR 72 {results[name]['k3']['success_rate']}, "
              f"test {results[name]['split']['success_rate']}", flush=True)
    data = {"command": command, "seed": seed, "teacher": TEACHER, "steps": steps, "eval_episodes": eval_episodes,
            "split": os.path.relpath(split, X.ROOT) if split.startswith(X.ROOT) else split,
            "split_sha256": X.file_digest(split), "labels": teacher, "models": results}
    X.write_report(report, report_lines(data), data)
    return data


COLUMNS = [   # (header, metric of one model's record, shown in %): results/capacity.md and docs/ceiling.md
    ("policy parameters", lambda r: r["parameters"], False),
    ("label accuracy, training", lambda r: r["accuracy"]["train"], True),
    ("held-out fresh", lambda r: r["accuracy"]["held_out"], True),
    ("test split's states", lambda r: r["accuracy"]["test"], True),
    ("decelerate labels right, held-out fresh", lambda r: r["decelerate_recall"]["held_out"], True),
    ("decelerate labels right, test split's states", lambda r: r["decelerate_recall"]["test"], True),
    ("SR driving, the 72", lambda r: r["k3"]["success_rate"], True),
    ("SR driving, test split", lambda r: r["split"]["success_rate"], True),
    ("CPU [s]", lambda r: r["cpu_seconds"], False)]


def capacity_lines(data):
    """The table of docs/ceiling.md and results/capacity.md: the labels, then one row per model."""
    labels = data["labels"]
    rows = [(f"{name}: {MODELS[name][0]}", str(data["seed"]), [r]) for name, r in data["models"].items()]
    return [f"`{data['command']}`: the teacher ({data['teacher']}) labelled "
            + "; ".join(f"{what} {labels[key]['episodes']:,} episodes, {labels[key]['labels']:,} labels "
                        f"({labels[key]['accelerate_share']:.0%} accelerate, the teacher's SR "
                        f"{labels[key]['success_rate']:.1%})"
                        for key, what in (("train", "for the fit:"), ("held_out", "held out:"),
                                          ("test", f"on {data['split']}:")))
            + f". Each fit: {data['steps']:,} minibatches.", "",
            *X.seeds_table("model", rows, COLUMNS)]


def report_lines(data):
    """results/capacity.md."""
    return ["# The capacity check: MAPS's networks fitted offline to the margin planner's decisions", "",
            "Label accuracy: the share of the labels the deterministic model (argmax) agrees with; decelerate labels "
            "right: the share of the teacher's decelerate labels (the minority: the decisions that yield) it gets right. "
            "SR driving: "
            f"the fitted model alone, {data['eval_episodes']} episodes drawn uniformly from the 72 with seed 0, and each "
            f"configuration of {data['split']} once; 3 learners.", "", *capacity_lines(data), "",
            "Each fit's accuracy on a fixed sample of its training labels, by minibatch:", "",
            *[f"- {name}: " + ", ".join(f"{n:,}: {a:.3f}" for n, a in r["curve"]) for name, r in data["models"].items()]]


@entry_point
def main(argv=None):
    parser = Parser(description=__doc__.split("\n")[0], prog="python -m research.capacity")
    parser.add_argument("--models", nargs="+", choices=list(MODELS), default=list(MODELS),
                        help="; ".join(f"{n}: {what}" for n, (what, _) in MODELS.items()))
    parser.add_argument("--seed", type=number(int, SEEDS), default=42)
    parser.add_argument("--episodes", type=number(int, "[1, inf)"), default=EPISODES,
                        help="fresh configurations labelled for the fit")
    parser.add_argument("--held-out", type=number(int, "[1, inf)"), default=HELD_OUT,
                        help="other fresh configurations labelled for the held-out accuracy")
    parser.add_argument("--steps", type=number(int, "[1, inf)"), default=STEPS, help="minibatches of each fit")
    parser.add_argument("--eval-episodes", type=number(int, "[1, inf)"), default=100,
                        help="closed-loop episodes on the 72 (seed 0)")
    parser.add_argument("--split", default=research_train.TEST_SPLIT,
                        help="the unseen configurations labelled and driven, each once (default splits/test.json)")
    parser.add_argument("--report", default="capacity", help="the results' name: results/REPORT.md and .json")
    parser.add_argument("--cache", default="runs/capacity", help="where the teacher's labels are kept between runs "
                        "(labelling is most of a run's time); --cache '' labels afresh and keeps nothing")
    args = parser.parse_args(argv)
    if not re.fullmatch(r"[\w-]+", args.report):
        fail(f"--report {args.report!r}: a name of letters, digits, '_' and '-' (it names results/REPORT.md)")
    Z.check_split(args.split)
    torch.set_num_threads(1)
    V.check_against_highway(S.configurations())
    command = " ".join(["python -m research.capacity", *map(shlex.quote, sys.argv[1:] if argv is None else argv)])
    capacity(args.models, args.seed, args.episodes, args.held_out, args.steps, args.eval_episodes,
             os.path.abspath(args.split), command, args.report, args.cache or None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
