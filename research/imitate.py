"""The imitation diagnostic (`python -m research.train --imitate`): not the paper's method, a ceiling for it.

    python -m research.train --preset paper --imitate              # 600 episodes of DAgger, seed 42
    python -m research.train --preset paper --imitate --no-master  # the same for a Worker that sees z = 0
    python -m research.train --preset paper --imitate --teacher planner --scenarios splits/train.json
                                                          # the planner's copy, on 1,000 generated
                                                          # configurations (the ceiling)

Instead of PPO, the Master and the Workers are trained end to end, by supervised learning, to
copy a privileged teacher with DAgger (Ross et al. 2011): the rule-based reference policy
(scenarios.rule_policy, --teacher rule) or the receding-horizon planner (planner.planner_policy,
--teacher planner). The gradient of the Worker's cross-entropy flows through z into the Master.
What it reaches is what these networks can represent when the learning signal is not the problem
(docs/investigation.md). The run folder is train.py's: episodes are logged as phase
"imitate", each fit as one line of updates.jsonl, and evaluate.py reads the result like any MAPS
run. Constants are ours.
"""
import numpy as np
import torch

import env as E
import planner
import scenarios as S
from evaluate import maps_policy
from maps import proto_plan

IMITATE_ROUND = 20     # episodes per DAgger round: the first round is the teacher's, then a fit
IMITATE_EPOCHS = 5     # passes over all labels so far, per fit
IMITATE_BATCH = 256    # minibatch size of the fit
IMITATE_LR = 1e-3      # Adam step size of the fit
TEACHERS = {"rule": S.rule_policy, "planner": planner.planner_policy}    # Config.teacher: policy(obs, env)


def imitate(run):
    """DAgger on the teacher (cfg.teacher), gradient through z (Master -> Worker).

    The first IMITATE_ROUND episodes are driven by the teacher; after that by the learned
    deterministic MAPS policy, while every visited state is labelled with the teacher's action.
    After each round the Master's policy net and the Worker's policy net are fitted together on
    all labels so far by cross-entropy, the Worker reading [kinematics, Master mean z] (z = 0
    with --no-master: the ceiling of a Worker that sees only its own state; with
    --worker-sees-all also s^M).
    run: a runfolder.Run (its networks, its player's 3-learner env on the 72 or cfg.scenarios,
    whose scenario draws are seeded cfg.seed + 1, its progress counters and log, and its PPO
    generator, which shuffles the labels). Plays cfg.imitate_episodes episodes.
    """
    cfg, env, progress, log = run.cfg, run.player.envs["phase2"], run.progress, run.log
    master, worker = run.master, run.worker
    env.reset(seed=cfg.seed + 1)                # the scenario draws of the episodes below
    params = list(master.policy_net.parameters()) + list(worker.policy_net.parameters())
    optimizer = torch.optim.Adam(params, lr=IMITATE_LR)
    teacher, data = TEACHERS[cfg.teacher], {"master": [], "kinematics": [], "label": []}
    for n in range(cfg.imitate_episodes):
        learned = None if n < IMITATE_ROUND else maps_policy(master, worker, use_master=cfg.master)
        obs, info = env.reset()
        done = False
        while not done:
            label = teacher(obs, env)
            for i in np.flatnonzero([c.on_road for c in env.learners]):
                data["master"].append(obs["master"])
                data["kinematics"].append(obs["workers"][i])
                data["label"].append(label[i])
            with torch.no_grad():   # the teacher's own round acts on its label (the planner is costly)
                obs, _, terminated, truncated, info = env.step(label if learned is None else learned(obs, env))
            done = terminated or truncated
        progress["episode"] += 1
        log.episode({"episode": progress["episode"], "phase": "imitate", "cycle": n // IMITATE_ROUND,
                     **E.episode_stats(info)})
        if (n + 1) % IMITATE_ROUND == 0 or n == cfg.imitate_episodes - 1:
            stats = fit(master, worker, data, optimizer, run.generator, cfg.master)
            log.update({"update": progress["updates"] + 1, "episode": progress["episode"], "phase": "imitate",
                        **stats})
            progress["updates"] += 1


def fit(master, worker, data, optimizer, generator, use_master):
    """IMITATE_EPOCHS passes of cross-entropy over all labelled states; returns the diagnostics
    (the last minibatch's loss, the accuracy over all labels, their number)."""
    m_obs = torch.as_tensor(np.stack(data["master"]))               # (N, 4 * N_max); 7 * N_max: --route-obs
    kinematics = torch.as_tensor(np.stack(data["kinematics"]))      # (N, 4); (N, 7): --route-obs
    labels = torch.as_tensor(np.array(data["label"]))               # (N,)
    for _ in range(IMITATE_EPOCHS):
        permutation = torch.randperm(len(labels), generator=generator)
        for start in range(0, len(labels), IMITATE_BATCH):
            mb = permutation[start:start + IMITATE_BATCH]
            z = proto_plan(master, m_obs[mb], use_master)            # (b, d), with gradient
            logits = worker(torch.cat([kinematics[mb], z, m_obs[mb]], -1))   # the policy reads its first columns
            loss = torch.nn.functional.cross_entropy(logits, labels[mb])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        logits = worker(torch.cat([kinematics, proto_plan(master, m_obs, use_master), m_obs], -1))
        accuracy = (logits.argmax(-1) == labels).float().mean().item()
    return {"imitate/loss": loss.item(), "imitate/accuracy": accuracy, "imitate/samples": len(labels)}
