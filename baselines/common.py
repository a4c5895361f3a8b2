"""What both baselines share: playing one episode into padded arrays, the CLI over a Config
dataclass, and the run folder (the same files train.py writes, so evaluate.py and the Fig. 4 plot
read every method alike), with train.py's contract: a checkpoint every few episodes, Ctrl-C keeps
the last one, `--resume DIR` continues from it with the numbers of a run never interrupted.

Observations are the ones the paper gives every method (MAPS §4.3, "Fair comparison"): each agent
its own kinematics s^{W_i} without z (obs["workers"][i], Eq. 4), the centralized parts the Master's
s^M (obs["master"], Eqs. 2-3) as the global state. Rewards are Eq. 7, per learner.
"""
import contextlib
import csv
import dataclasses
import json
import sys
import time

import numpy as np
import torch

import env as E
import scenarios as S
import vector_env as V
from train import (CSV_FIELDS, Parser, RunLog, add_config_flags, atomic_write, check_out, checkpoint_fits, entry_point,
                   fail, load_checkpoint, resumed_config, save_checkpoint, start_run)


# --- one episode as padded arrays ----------------------------------------------------------------
def make_env(cfg):
    """The env a baseline trains on: the 72 configurations with cfg.learners learners, played one
    episode at a time on the vector env with one row (vector_env.py: bit-identical to
    env.IntersectionEnv, the same numbers, without highway-env's per-step cost), its scenario
    draws (uniform over the 72) seeded cfg.seed."""
    env = V.VectorIntersectionEnv(S.configurations(), cfg.learners, 1, autoreset_mode=V.AutoresetMode.DISABLED)
    env.reset(seed=cfg.seed)
    return env


def play_episode(env, act):
    """Play one episode on `env` (make_env's: one row) with `act(obs) -> (k,) int actions`, obs
    the row's {"master": (4 N_max,), "workers": (k, 4)}; return it as arrays of one length.

    T is the number of decisions taken, k the learners. Returns a dict:
        state (T+1, 4 N_max): s^M at t = 0..T;  obs (T+1, k, 4): each learner's kinematics
        alive (T+1, k): learner on the road at the start of step t (info["active"]); at T, still
            on the road after the last step (only ever true after a time-limit truncation)
        actions (T, k) int;  rewards (T, k): Eq. 7, 0 where not alive
        done (T, k): learner i's path ends at step t (it arrived, crashed, or the episode
            terminated); a truncation is not an end (it is bootstrapped)
        terminated: bool;  stats: env.episode_stats of the last info (one row of episodes.csv)
    """
    row = lambda arrays: {key: value[0] if value.ndim > 1 else value.tolist()[0]     # its scalars as Python's,
                          for key, value in arrays.items()}                          # as highway-env gives them
    obs, info = env.reset()
    obs = row(obs)
    ep = {"state": [obs["master"]], "obs": [obs["workers"]], "alive": [], "actions": [], "rewards": [], "done": []}
    while True:
        actions = np.asarray(act(obs), dtype=np.int64)
        obs, reward, terminated, truncated, info = env.step(actions[None])
        obs, reward, info = row(obs), row(reward), row(info)
        terminated, truncated = terminated.tolist()[0], truncated.tolist()[0]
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
def parse_config(cls, algo, argv, description):
    """The CLI over the dataclass `cls` (train.add_config_flags), plus --resume DIR. Returns
    (config, resume?); bad input, a --resume folder without a usable `algo` checkpoint or an
    --out that holds a run (without --force) is one `error:` line."""
    parser = Parser(description=description)
    parser.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    add_config_flags(parser, cls)
    given = vars(parser.parse_args(argv))
    resume = given.pop("resume")
    if resume:
        return resumed_config(resume, cls, algo, given), True
    try:
        cfg = cls(**given)
    except ValueError as e:
        parser.error(str(e))
    check_out(cfg.out, cfg.force)
    return cfg, False


@contextlib.contextmanager
def stops_cleanly(out, log):
    """Around a run's training loop: Ctrl-C closes the logs and ends the run with one line naming
    its checkpoint and exit status 130; a non-finite loss (FloatingPointError) with one error line
    (exit status 2). Either way summary.json is not written: the run is visibly unfinished."""
    try:
        yield
    except KeyboardInterrupt:
        log.close()
        print(f"\ninterrupted: {out}/checkpoint.pt holds the last checkpoint; continue with --resume {out}",
              file=sys.stderr)
        raise SystemExit(130) from None
    except FloatingPointError as e:
        log.close()
        fail(f"{e}: the run stopped; {out}/checkpoint.pt holds its last checkpoint")


# --- the run folder --------------------------------------------------------------------------------
class RunFolder:
    """config.json, episodes.csv and updates.jsonl (train.RunLog), checkpoint.pt and summary.json.

    Training episodes are logged as phase "phase2", cycle 0, so the columns match MAPS's Phase 2.
    Episodes that are not part of the training budget (QMIXwD's demonstration stage) go to
    `pretrain.csv` with the same columns and count in summary.json as pretrain_*.

    checkpoint.pt holds the learner's state_dict() (networks, optimizers, counters), the replay's,
    the RNG streams (`rng`, a NumPy Generator; the env's scenario sampler; torch's global RNG)
    and this folder's own: written at the start, every cfg.checkpoint_every episodes (both
    stages counted) and at the end. `resume` loads all of them back; `episodes` is then how many
    were played, so the training loop continues at the next one.
    """

    def __init__(self, cfg, algo, learner, replay, rng, env, resume=False):
        self.out, self.every = cfg.out, cfg.checkpoint_every
        self.learner, self.replay, self.rng, self.env = learner, replay, rng, env
        self.config = {"algo": algo, **dataclasses.asdict(cfg)}
        self.pretrain, self.train, self.episodes, self.start = [], [], 0, time.perf_counter()
        if resume:
            state = load_checkpoint(self.out, algo, config=type(cfg))
            with checkpoint_fits(self.out, "cannot be resumed"):
                learner.load_state_dict(state)
                replay.load_state_dict(state["replay"])
                rng.bit_generator.state = state["rng"]["numpy"]
                env.np_random.bit_generator.state = state["rng"]["env"]
                torch.set_rng_state(state["rng"]["torch"])
                run = state["run"]
                self.pretrain, self.train, self.episodes = run["pretrain"], run["train"], run["episodes"]
                self.start -= run["wall_seconds"]
                updates = run["updates"]
            self.log = RunLog(self.out, len(self.train), updates)     # refuses cut logs
            start_run(self.out, resume=True)
        else:
            check_out(self.out, cfg.force)
            start_run(self.out)
            atomic_write(f"{self.out}/config.json", lambda f: json.dump(self.config, f, indent=1))
            self.log = RunLog(self.out)
            self.save()

    def episode(self, stats, pretrain=False):
        """Log one finished episode (after its learning step); every cfg.checkpoint_every, save."""
        if pretrain:
            self.pretrain.append(stats)
        else:
            self.train.append(stats)
            self.log.episode({"episode": len(self.train), "phase": "phase2", "cycle": 0, **stats})
        self.episodes += 1
        if self.episodes % self.every == 0:
            self.save()

    def save(self):
        """checkpoint.pt, written atomically."""
        rng = {"numpy": self.rng.bit_generator.state, "env": self.env.np_random.bit_generator.state,
               "torch": torch.get_rng_state()}
        run = {"pretrain": self.pretrain, "train": self.train, "episodes": self.episodes,
               "updates": self.log.n_updates, "wall_seconds": time.perf_counter() - self.start}
        save_checkpoint(self.out, {"config": self.config, **self.learner.state_dict(),
                                   "replay": self.replay.state_dict(), "rng": rng, "run": run})

    def finish(self):
        self.save()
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


def replay_state(data, size, **counters):
    """A replay's state_dict: its first `size` entries as tensors (weights_only loads them) and its counters."""
    return {"data": {k: torch.from_numpy(v[:size].copy()) for k, v in data.items()}, "size": size, **counters}


def load_replay(data, state):
    """Put replay_state's entries back into the preallocated arrays `data`; returns its counters."""
    for k, v in data.items():
        v[:] = 0
        v[:state["size"]] = state["data"][k].numpy()
    return {k: v for k, v in state.items() if k != "data"}


@entry_point
def main(cls, algo, train, description, argv=None):
    """`python -m baselines.<algo>`: parse the flags into `cls`, train (or resume), print the summary."""
    V.check_against_highway(S.configurations())    # one line where this machine rounds otherwise; training goes on
    cfg, resume = parse_config(cls, algo, argv, description)
    print(dataclasses.asdict(cfg))
    print(train(cfg, resume))
    return 0
