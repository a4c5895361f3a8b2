"""The imitation diagnostic (`python -m research.train --imitate`): not the paper's method, a ceiling for it.

    python -m research.train --preset paper --imitate              # 600 episodes of DAgger, seed 42
    python -m research.train --preset paper --imitate --no-master  # the same for a Worker that sees z = 0
    python -m research.train --preset paper --imitate --teacher planner --scenarios splits/train.json
                                                          # the planner's copy, on 1,000 generated
                                                          # configurations (the ceiling)
    python -m research.ceiling                                     # at scale, on fresh configurations

Instead of PPO, the Master and the Workers are trained end to end, by supervised learning, to
copy a privileged teacher with DAgger (Ross et al. 2011): the rule-based reference policy
(tools.rule.rule_policy, --teacher rule) or the receding-horizon planner (tools.planner.planner_policy,
--teacher planner; with a safety margin, --teacher planner-margin). The gradient of the Worker's cross-entropy flows through z into the Master.
What it reaches is what these networks can represent when the learning signal is not the problem
(docs/investigation.md). The run folder is train.py's: episodes are logged as phase
"imitate", each fit as one line of updates.jsonl, and evaluate.py reads the result like any MAPS
run. Constants are ours.

Play. A round's episodes are played cfg.lockstep at a time in lockstep on the vector env
(vector_env.py, bit-identical to env.IntersectionEnv), the learned policy's forward passes
batched over the rows still running. The teachers label the running rows: the rule policy
reads highway-env's vehicles, so each row on its own, on a highway-env view of the row
(rule_teacher, vector_env.highway_view); the planner searches all of them in one batch
(planner.planner_actions), each row as planner.planner_policy would. Every policy here is
deterministic, so an episode's only draw is its configuration: episode n plays the n-th of one
sequence seeded cfg.seed + 1, drawn before play (drawn_configurations), the draws
env.IntersectionEnv makes when it plays the episodes one by one (with --scenarios fresh, its own
fresh configuration; with --imitate-label-share, which of its decisions are labelled is drawn
from its own stream too, label_masks). So with --lockstep 1 every
episode, label and fit is that of the same DAgger played on env.IntersectionEnv, number for
number; with more, the teacher's round is the same (tests/test_research_train.py), and a learned
round could differ only where a batched forward pass rounds a near-tie of the Worker's logits
the other way.
"""
import functools

import numpy as np
import torch
from gymnasium.utils import seeding

import env as E
import vector_env as V
from evaluate import maps_policy
from maps import proto_plan
from tools import planner
from tools.rule import rule_policy

IMITATE_ROUND = 20     # episodes per DAgger round (Config.imitate_round's default): the first round is the
                       # teacher's, then a fit after each
IMITATE_EPOCHS = 5     # passes over all labels so far, per fit (with Config.imitate_replay: imitate_fit_steps draws)
IMITATE_BATCH = 256    # minibatch size of the fit
IMITATE_LR = 1e-3      # Adam step size of the fit
LABEL_STREAM = 2       # SeedSequence([seed, episode, LABEL_STREAM]): which of an episode's states are labelled


def rule_teacher(venv, rows):
    """(len(rows), k): tools.rule.rule_policy's actions for rows `rows`, each on a highway-env view of its row."""
    return np.array([rule_policy(None, V.highway_view(venv, b)) for b in rows], int).reshape(len(rows), -1)


TEACHERS = {"rule": rule_teacher,            # Config.teacher: teacher(venv, rows) -> (len(rows), k), the rows'
            "planner": planner.planner_actions,                                  # privileged actions
            "planner-margin": functools.partial(planner.planner_actions, margin=planner.MARGIN)}   # with a gap


def imitate(trainer):
    """DAgger on the teacher (cfg.teacher), gradient through z (Master -> Worker).

    The first cfg.imitate_round episodes are driven by the teacher; after that by the learned
    deterministic MAPS policy, while the visited states are labelled with the teacher's action
    (every one, or with cfg.imitate_label_share < 1 that share of them, drawn per episode and
    decision). After each round the Master's policy net and the Worker's policy net are fitted
    together by cross-entropy (fit), the Worker reading [kinematics, Master mean z] (z = 0 with
    --no-master: the ceiling of a Worker that sees only its own state; with --worker-sees-all also
    s^M): on all labels so far, or with cfg.imitate_replay on the newest labels (fit).
    trainer: a research.train.Trainer (its networks, its 3-learner env on the 72, cfg.scenarios or
    fresh configurations, its run's progress counters and log, and its PPO generator, which
    shuffles the labels). Plays cfg.imitate_episodes episodes, a round's episodes cfg.lockstep at a time
    (play_and_label).
    """
    cfg, env, progress, log = trainer.cfg, trainer.envs["phase2"], trainer.run.progress, trainer.run.log
    master, worker = trainer.master, trainer.worker
    params = list(master.policy_net.parameters()) + list(worker.policy_net.parameters())
    optimizer = torch.optim.Adam(params, lr=IMITATE_LR)
    data = {"master": [], "kinematics": [], "label": []}
    if not trainer.fresh:
        drawn = drawn_configurations(env.scenarios, cfg.seed + 1, cfg.imitate_episodes)
    for start in range(0, cfg.imitate_episodes, cfg.imitate_round):
        stop = min(start + cfg.imitate_round, cfg.imitate_episodes)
        learned = None if start == 0 else maps_policy(master, worker, use_master=cfg.master)
        scenarios = (trainer.draw_fresh(range(start, stop)) if trainer.fresh else drawn[start:stop])
        for first in range(start, stop, cfg.lockstep):
            episodes = range(first, min(first + cfg.lockstep, stop))
            venv = trainer.lockstep_env(env, len(episodes))
            masks = None if learned is None else label_masks(cfg.seed, episodes, cfg.imitate_label_share)
            group = scenarios[first - start:first - start + len(episodes)]
            for labelled, info in play_and_label(venv, group, TEACHERS[cfg.teacher], learned, masks):
                for key in data:
                    data[key].extend(labelled[key])
                progress["episode"] += 1
                log.episode({"episode": progress["episode"], "phase": "imitate", "cycle": start // cfg.imitate_round,
                             **E.episode_stats(info)})
        if cfg.imitate_replay:
            for key in data:        # the newest imitate_replay labels
                del data[key][:-cfg.imitate_replay]
        stats = fit(master, worker, data, optimizer, trainer.generator, cfg.master,
                    cfg.imitate_fit_steps if cfg.imitate_replay else 0)
        log.update({"update": progress["updates"] + 1, "episode": progress["episode"], "phase": "imitate", **stats})
        progress["updates"] += 1


def label_masks(seed, episodes, share):
    """(len(episodes), MAX_STEPS) bools: which decisions of each episode the teacher labels, each
    with probability `share`, from the episode's own stream (the same for any --lockstep); None
    (every one) when share is 1."""
    if share >= 1:
        return None
    return np.stack([np.random.default_rng([seed, e, LABEL_STREAM]).random(E.MAX_STEPS) < share for e in episodes])


def drawn_configurations(scenarios, seed, episodes):
    """The configurations of the imitation's episodes, in episode order: uniform draws from
    `scenarios`, those env.IntersectionEnv makes on one reset() per episode after a seeding
    reset(seed=seed), which draws one of its own. Drawn before play, so they do not depend on
    --lockstep."""
    rng, _ = seeding.np_random(seed)
    draws = [scenarios[int(rng.integers(len(scenarios)))] for _ in range(episodes + 1)]
    return draws[1:]


def play_and_label(venv, scenarios, teacher, learned=None, masks=None):
    """Play one episode of each of `scenarios` at once, in lockstep on venv (one row each), and
    label the states a learner is on the road in with the teacher's action.

    Each decision the teacher labels the running rows (TEACHERS: privileged), and the rows act
    on their labels, or with `learned` (evaluate.maps_policy, deterministic) on the learned
    policy's actions, its forward passes batched over the rows still running; then with `masks`
    ((B, MAX_STEPS) bools, label_masks) the teacher labels only the rows whose mask is set at
    their decision.
    teacher: teacher(venv, rows) -> (len(rows), k) actions.
    Returns, per episode in order, ({"master": [s^M], "kinematics": [s^{W_i}], "label": [a]},
    its last info): its labels in step order, learner by learner; with one episode at a time these
    are what the same episode played on env.IntersectionEnv gives (tests/test_research_train.py).
    """
    obs, info = venv.reset(options={"scenarios": scenarios})
    labelled = [{"master": [], "kinematics": [], "label": []} for _ in scenarios]
    while venv.running.any():
        playing = np.flatnonzero(venv.running)
        asked = playing if masks is None else playing[masks[playing, venv.steps[playing]]]
        labels = teacher(venv, asked) if len(asked) else np.zeros((0, venv.n_learners), int)   # (len(asked), k)
        on_road = venv.on_road[np.arange(venv.num_envs)[:, None], venv.learner_slots]    # (B, k)
        for b, label in zip(asked, labels):
            for i in np.flatnonzero(on_road[b]):
                labelled[b]["master"].append(obs["master"][b])
                labelled[b]["kinematics"].append(obs["workers"][b, i])
                labelled[b]["label"].append(label[i])
        actions = np.full((venv.num_envs, venv.n_learners), E.ACCELERATE)
        with torch.no_grad():
            if learned is None:     # the teacher drives
                actions[playing] = labels
            else:                   # the learned policy drives
                actions[playing] = learned({key: value[playing] for key, value in obs.items()}, None)
        obs, _, _, _, info = venv.step(actions)
    return [(labelled[b], {key: value[b] for key, value in info.items()}) for b in range(venv.num_envs)]


def fit(master, worker, data, optimizer, generator, use_master, steps=0):
    """Cross-entropy on the labelled states: IMITATE_EPOCHS passes over all of them (DAgger's
    aggregate), or with steps > 0 (Config.imitate_replay: data holds the newest labels) that many
    minibatches drawn uniformly from them, a cost that does not grow with their number. Returns
    the diagnostics (the last minibatch's loss, the accuracy over all labels, their number)."""
    m_obs = torch.as_tensor(np.stack(data["master"]))               # (N, 4 * N_max); 7 * N_max: --route-obs
    kinematics = torch.as_tensor(np.stack(data["kinematics"]))      # (N, 4); (N, 7): --route-obs
    labels = torch.as_tensor(np.array(data["label"]))               # (N,)
    for mb in minibatches(len(labels), generator, steps):
        loss = imitation_loss(master, worker, m_obs[mb], kinematics[mb], labels[mb], use_master)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return {"imitate/loss": loss.item(), "imitate/accuracy": accuracy(master, worker, m_obs, kinematics, labels,
                                                                       use_master), "imitate/samples": len(labels)}


def minibatches(n, generator, steps=0):
    """The label indices of fit's minibatches: IMITATE_EPOCHS shuffled passes over n labels, or
    `steps` uniform draws of IMITATE_BATCH of them."""
    if steps:
        for _ in range(steps):
            yield torch.randint(n, (IMITATE_BATCH,), generator=generator)
        return
    for _ in range(IMITATE_EPOCHS):
        permutation = torch.randperm(n, generator=generator)
        for start in range(0, n, IMITATE_BATCH):
            yield permutation[start:start + IMITATE_BATCH]


def imitation_loss(master, worker, m_obs, kinematics, labels, use_master):
    """The Worker's cross-entropy on the labels, its gradient flowing through z into the Master."""
    z = proto_plan(master, m_obs, use_master)                           # (b, d), with gradient
    logits = worker(torch.cat([kinematics, z, m_obs], -1))              # the policy reads its first columns
    return torch.nn.functional.cross_entropy(logits, labels)


def accuracy(master, worker, m_obs, kinematics, labels, use_master):
    """The share of labels the deterministic policy (argmax over the Worker's logits) agrees with."""
    return (decisions(master, worker, m_obs, kinematics, use_master) == labels).float().mean().item()


def decisions(master, worker, m_obs, kinematics, use_master):
    """The deterministic policy's actions on labelled states: argmax over the Worker's logits at the Master's mean z."""
    with torch.no_grad():
        return worker(torch.cat([kinematics, proto_plan(master, m_obs, use_master), m_obs], -1)).argmax(-1)
