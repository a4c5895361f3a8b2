"""What both baselines share: playing one episode into padded arrays, the CLI over a Config
dataclass, and the run folder (the same files train.py writes, so evaluate.py and the Fig. 4 plot
read every method alike).

Observations are the ones the paper gives every method (MAPS §4.3, "Fair comparison"): each agent
its own kinematics s^{W_i} without z (obs["workers"][i], Eq. 4), the centralized parts the Master's
s^M (obs["master"], Eqs. 2-3) as the global state. Rewards are Eq. 7, per learner.
"""
import argparse
import csv
import dataclasses
import json
import os
import time

import numpy as np
import torch

import env as E
from runfolder import CSV_FIELDS, RunLog, add_config_flags, atomic_write, save_checkpoint


# --- one episode as padded arrays ----------------------------------------------------------------
def play_episode(env, act):
    """Play one episode with `act(obs) -> (k,) int actions`; return it as arrays of one length.

    T is the number of decisions taken, k the learners. Returns a dict:
        state (T+1, 4 N_max): s^M at t = 0..T;  obs (T+1, k, 4): each learner's kinematics
        alive (T+1, k): learner on the road at the start of step t (info["active"]); at T, still
            on the road after the last step (only ever true after a time-limit truncation)
        actions (T, k) int;  rewards (T, k): Eq. 7, 0 where not alive
        done (T, k): learner i's path ends at step t (it arrived, crashed, or the episode
            terminated); a truncation is not an end (it is bootstrapped)
        terminated: bool;  stats: env.episode_stats of the last info (one row of episodes.csv)
    """
    obs, info = env.reset()
    ep = {"state": [obs["master"]], "obs": [obs["workers"]], "alive": [], "actions": [], "rewards": [], "done": []}
    while True:
        actions = np.asarray(act(obs), dtype=np.int64)
        obs, reward, terminated, truncated, info = env.step(actions)
        ep["alive"].append(info["active"])
        ep["actions"].append(actions)
        ep["rewards"].append(reward["workers"])
        ep["done"].append(info["active"] & (info["arrived"] | info["crashed"] | terminated))
        ep["state"].append(obs["master"])
        ep["obs"].append(obs["workers"])
        if terminated or truncated:
            break
    ep["alive"].append(~info["arrived"] & ~info["crashed"] & (not terminated))
    out = {k: np.array(v, dtype=np.float32) for k, v in ep.items() if k != "actions"}
    out["actions"] = np.array(ep["actions"], dtype=np.int64)
    out["terminated"] = bool(terminated)
    out["stats"] = E.episode_stats(info)
    return out


# --- the CLI over a Config dataclass ---------------------------------------------------------------
def parse_config(cls, argv, description):
    """The CLI over the dataclass `cls` (runfolder.add_config_flags); a bad value gives one
    `error:` line and exit status 2."""
    parser = argparse.ArgumentParser(description=description)
    add_config_flags(parser, cls)
    try:
        return cls(**vars(parser.parse_args(argv)))
    except ValueError as e:
        parser.error(str(e))


# --- the run folder --------------------------------------------------------------------------------
class RunFolder:
    """config.json, episodes.csv and updates.jsonl (runfolder.RunLog), checkpoint.pt and summary.json.

    Training episodes are logged as phase "phase2", cycle 0, so the columns match MAPS's Phase 2.
    Episodes that are not part of the training budget (QMIXwD's demonstration stage) go to
    `pretrain.csv` with the same columns and count in summary.json as pretrain_*."""

    def __init__(self, cfg, algo):
        self.out = cfg.out
        os.makedirs(self.out, exist_ok=True)
        self.config = {"algo": algo, **dataclasses.asdict(cfg)}
        atomic_write(f"{self.out}/config.json", lambda f: json.dump(self.config, f, indent=1))
        self.log = RunLog(self.out)
        self.pretrain = []
        self.train = []
        self.start = time.perf_counter()

    def episode(self, stats, pretrain=False):
        if pretrain:
            self.pretrain.append(stats)
            return
        self.train.append(stats)
        self.log.episode({"episode": len(self.train), "phase": "phase2", "cycle": 0, **stats})

    def save(self, state):
        """checkpoint.pt, written atomically; `state` gets the config added."""
        save_checkpoint(self.out, {"config": self.config, **state})

    def finish(self, state):
        self.save(state)
        self.log.close()
        if self.pretrain:
            def write(f):
                w = csv.DictWriter(f, CSV_FIELDS)
                w.writeheader()
                for n, s in enumerate(self.pretrain, 1):
                    w.writerow({"episode": n, "phase": "pretrain", "cycle": -1, **s})
            atomic_write(f"{self.out}/pretrain.csv", write)
        last = self.train[-100:]
        summary = {"train_episodes": len(self.train),
                   "train_collisions": sum(s["collision"] for s in self.train),
                   "train_successes": sum(s["success"] for s in self.train),
                   "phase1_episodes": 0, "phase1_collisions": 0,
                   "pretrain_episodes": len(self.pretrain),
                   "pretrain_collisions": sum(s["collision"] for s in self.pretrain),
                   "last100_success_rate": float(np.mean([s["success"] for s in last])) if last else None,
                   "wall_seconds": round(time.perf_counter() - self.start, 2)}
        atomic_write(f"{self.out}/summary.json", lambda f: json.dump(summary, f, indent=1))
        return summary


def greedy_policy(network):
    """policy(obs, env) -> (k,) actions: each learner's argmax of `network` over its own
    kinematics (one shared network: any number of learners, so the 5-learner test runs too)."""
    network.eval()

    def policy(obs, env):
        with torch.no_grad():
            return network(torch.as_tensor(obs["workers"])).argmax(-1).numpy()
    return policy


def main(cls, train, description, argv=None):
    """`python -m baselines.<algo>`: parse the flags into `cls`, train, print the summary."""
    cfg = parse_config(cls, argv, description)
    print(dataclasses.asdict(cfg))
    print(train(cfg))
    return 0
