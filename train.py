"""Train MAPS: Algorithm 1 (alternating Master-Worker PPO) inside the incremental protocol (§3.7).

    python train.py                   # the default: 55,000 episodes on two cores, seed 42
    python train.py --preset recipe   # the studies' recipe: 10,000 episodes (research/)
    python train.py --preset paper    # the paper's configuration (App. A): Phase 1 (1 learner),
                                      # then Phase 2 (3 learners, 3 cycles x 300 episodes)
    python train.py --resume DIR      # continue an interrupted run (the same numbers as if it was not)

Beside the paper (§3.7, Algorithm 1): `run_episodes` is ExecuteEpisode, `Trainer.update`
UpdatePPO, `which_modules_learn` lines 13-19, `algorithm_1` the loop, `phase1` Phase 1 of the
incremental protocol and `train` the whole run. Config's defaults are the paper's values; the
recipe departs from them where the paper taken literally does not learn: running-statistics
normalization of observations and rewards (SB3's VecNormalize), 256-episode batches, one joint
cycle of 10,000 episodes, no Phase 1 and the proto-plan's std at 0.2 (docs/deviations.md says
why, row by row). The default preset is the recipe with minibatches of 1,024 and 55,000 episodes,
each batch played ahead (PlayAhead) on a second core (docs/default.md). The plumbing (run
folder, checkpoint, --resume, the command line) is the last part of this file, and a student may
skip it; research/train.py adds the research switches by subclassing Trainer.
"""
import argparse
import contextlib
import copy
import csv
import dataclasses
import functools
import io
import json
import math
import multiprocessing
import os
import pickle
import random
import shlex
import signal
import sys
import time

import numpy as np
import torch
from gymnasium.utils import seeding
from tqdm import tqdm

import env as E
import scenarios as S
from maps import Master, RunningNorm, Worker, proto_plan
from ppo import RolloutBuffer, concat_batches, ppo_update

try:                      # the episodes as arrays, many at once (vector_env.py); without it env.Lockstep
    import vector_env as V
except ImportError:
    V = None

SEEDS = f"[0, {2 ** 32 - 1}]"     # what every seeded generator here takes (NumPy's np.random.seed)


def option(default, help, within=None, choices=None):
    """A Config field with its --help line (naming the value's source) and the values it takes:
    `within` an interval for a number ("[1, inf)", "(0, 1]"), `choices` for a string."""
    return dataclasses.field(default=default, metadata={"help": help, "within": within, "choices": choices})


@dataclasses.dataclass
class Config:
    """Every setting of a run; the defaults are the paper's (App. A), each help names its source."""
    # environment (MAPS §3.5, §4.2)
    learners: int = option(3, "learning vehicles in Phase 2 (§4.2.3: 3 of the 5)", f"[1, {E.N_MAX}]")
    master_reward: str = option("min", "Master reward aggregation: min (Eq. 8) or mean (§3.5.2 ablation)",
                                choices=("min", "mean"))
    # networks (MAPS §3.6)
    proto_dim: int = option(4, "d, the proto-plan size (App. A: Embedding Dimension 4)", "[1, inf)")
    log_std_init: float = option(0.0, "initial log-std of the Master's Gaussian (SB3 default)",
                                 "[-20, 2]")                  # SAC's clamp of log-stds
    master: bool = option(True, "use the Master; --no-master is the control: Workers get z = 0 (Eq. 11) and "
                          "the Master never learns (ours)")
    # PPO (App. A; SB3 defaults where it is silent)
    learning_rate: float = option(0.005, "Adam step size, Master and Workers (App. A)", "(0, 1]")
    adam_eps: float = option(1e-5, "Adam epsilon (SB3 ActorCriticPolicy default)", "(0, 1]")
    batch_size: int = option(32, "PPO minibatch size (App. A: Batch Size)", "[1, inf)")
    n_epochs: int = option(10, "PPO epochs per update (SB3 default)", "[1, inf)")
    clip_range: float = option(0.2, "PPO clip epsilon (App. A)", "(0, 1]")
    gamma: float = option(0.99, "discount (App. A)", "[0, 1]")
    gae_lambda: float = option(0.95, "GAE lambda (SB3 default)", "[0, 1]")
    ent_coef: float = option(0.0, "entropy bonus (SB3 default)", "[0, inf)")
    vf_coef: float = option(0.5, "value-loss weight (SB3 default)", "[0, inf)")
    max_grad_norm: float = option(0.5, "gradient clipping norm (SB3 default)", "(0, inf)")
    episodes_per_update: int = option(2, "episodes collected per PPO update (App. A: Every 2 Episodes)", "[1, inf)")
    obs_norm: bool = option(False, "standardize observations by running mean/std (SB3 VecNormalize; ours)")
    reward_norm: bool = option(False, "scale rewards by the running std of the discounted return (VecNormalize; ours)")
    # Algorithm 1 (App. A)
    cycles: int = option(3, "Algorithm 1 cycles (App. A: Total Cycles)", "[1, inf)")
    episodes_per_cycle: int = option(300, "episodes per cycle (App. A)", "[1, inf)")
    schedule: str = option("alternate", "alternate: Algorithm 1; joint: both modules learn in every cycle (ours)",
                           choices=("alternate", "joint"))
    play_ahead: bool = option(False, "play each batch before the previous batch's PPO update, with the parameters "
                              "from before it: the modules act one update behind, so playing and learning can "
                              "overlap (ours; PlayAhead)")
    cores: int = option(1, "2: the batch played ahead plays in a second process, on another core, while this one "
                        "learns: the same numbers as 1 (ours; needs --play-ahead)", "[1, 2]")
    # incremental protocol (§3.7.1); the convergence criterion is ours
    phase1: bool = option(True, "run Phase 1 (1 learner) before Phase 2 (§3.7.1)")
    phase1_window: int = option(50, "Phase 1 converges when the success rate over this many episodes ...", "[1, inf)")
    phase1_target: float = option(0.9, "... reaches this (ours)", "[0, 1]")
    phase1_max_episodes: int = option(900, "Phase 1 budget in episodes (ours)", "[1, inf)")
    # I/O
    seed: int = option(42, "random seed (App. A); episode n draws from its own streams, seeded by (seed, n)",
                       SEEDS)
    out: str = option("", "run folder (default runs/seed<SEED>)")
    force: bool = option(False, "overwrite --out if it already holds a run (its summary.json goes first)")
    progress: bool = option(True, "show a tqdm progress bar")
    lockstep: int = option(32, "episodes played at once on the vector env (vector_env.py), their forward passes "
                           "batched (the recipe: 256, its whole batch); 1 plays them one at a time, the numbers of "
                           "the highway-env loop, more round the forward passes differently (ours)", "[1, inf)")
    checkpoint_seconds: float = option(60.0, "write checkpoint.pt between two batches once this many seconds "
                                       "have passed since the last save (it is also written after every stage; "
                                       "ours)", "[0, inf)")

    GROUPS = {"environment": "learners", "networks": "proto_dim", "PPO": "learning_rate", "Algorithm 1": "cycles",
              "incremental protocol (Phase 1)": "phase1", "I/O": "seed"}    # --help's groups: their first field

    def __post_init__(self):
        validate(self, [(self.cores == 1 or self.play_ahead, "--cores 2 plays a batch ahead: add --play-ahead")])
        self.out = self.out or f"runs/seed{self.seed}"


# the prototype's recipe (docs/investigation.md): normalization, entropy bonus, large batches, no
# Phase 1, joint updates, 11x the paper's budget
PROTOTYPE = dict(obs_norm=True, reward_norm=True, learning_rate=3e-4, ent_coef=0.01, episodes_per_update=32,
                 n_epochs=5, batch_size=256, phase1=False, schedule="joint", cycles=1, episodes_per_cycle=10000)
# batches 8x the prototype's, played at once on the vector env, with the PPO step scaled to them
# (a batch-size sweep at 10,000 episodes: the scaling study's, research/)
SCALED = dict(episodes_per_update=256, lockstep=256, batch_size=2048, n_epochs=10, learning_rate=1e-3)
RECIPE = dict(PROTOTYPE, log_std_init=-1.6, **SCALED)     # + proto-plan std 0.2: the studies' recipe (research/)
PRESETS = {
    "default": dict(RECIPE, batch_size=1024, episodes_per_cycle=55000, play_ahead=True, cores=2),   # the CLI's:
    # the recipe with twice its minibatches per epoch and 5.5x its budget, the playing beside the learning
    # on two cores, in five minutes (docs/default.md)
    "recipe": RECIPE,
    "paper": {},                                               # Config's defaults: the paper's recipe
    "prototype": PROTOTYPE,
    "smoke": dict(cycles=3, episodes_per_cycle=4, phase1_max_episodes=4, phase1_window=4, progress=False),
}
DEFAULT_PRESET = "default"


class RewardScale:
    """Rewards divided by the running std of their discounted return, clipped to +-10: SB3
    VecNormalize's reward normalization (ours; the paper forgoes reward normalization, §3.5.1).
    Disabled, it passes rewards through. Its statistics take in a batch's discounted returns after
    the batch's PPO update, like the observation statistics."""

    def __init__(self, gamma=0.99, enabled=False):
        self.gamma, self.enabled = gamma, enabled
        self.stats = RunningNorm(())        # of the discounted return

    def __call__(self, reward):
        if not self.enabled:
            return reward
        return np.clip(reward / np.sqrt(self.stats.var.item() + self.stats.eps), -10.0, 10.0)

    def update(self, seen):
        if seen:
            self.stats.update(torch.tensor(seen, dtype=torch.float32))


# --- one episode (Algorithm 1, lines 7-8: ExecuteEpisode, and the trajectory into the buffers) ----
def episode_streams(seed, episode):
    """Episode number `episode`'s random streams, from np.random.SeedSequence([seed, episode]): the
    env's reset seed (it draws the configuration) and a torch.Generator for every action sampled.
    They depend on nothing else, so an episode plays the same alone or beside others (--lockstep)."""
    env_seed, torch_seed = np.random.SeedSequence([seed, episode]).generate_state(2, np.uint64)
    return int(env_seed), torch.Generator().manual_seed(int(torch_seed))


def run_episodes(venv, master, worker, buffers, streams, reward_scale=None, use_master=True, scenarios=None):
    """Play venv.num_envs episodes in lockstep, both modules stochastic, into their buffers.

    Each step the Master samples z (Eq. 5) from s^M and every learner's Worker reads [its x, y, vx,
    vy, z] (Eq. 4) and samples an action (Eq. 6), the running episodes' forward passes batched.
    A learner's path ends at its own terminal step (it arrived or crashed, §3.5.3) with V = 0; at
    the episode's end its open paths end the same way if it terminated, and are bootstrapped if it
    was cut at the time limit (the Master with V_M(s_T), a Worker with V_W at s_T and the mean z).
    buffers: per episode {"master": RolloutBuffer or None, "workers": [RolloutBuffer] * k or None}
    (None: that module is not learning). streams: per episode, episode_streams'. scenarios: per
    episode its configuration, or None to draw it with the env seed as env.reset(seed) does.
    reward_scale: {"master": RewardScale, "workers": RewardScale}, or None for the raw rewards.
    Returns each episode's statistics (a row of episodes.csv) and the discounted returns that
    each RewardScale takes in (none while it is disabled).
    """
    k = venv.n_learners
    reward_scale = reward_scale or {"master": RewardScale(), "workers": RewardScale()}
    generators = [generator for _, generator in streams]
    drawn = [venv.scenarios[int(seeding.np_random(env_seed)[0].integers(len(venv.scenarios)))]
             for env_seed, _ in streams]
    scenarios = [s if s is not None else d for s, d in zip(scenarios or [None] * len(drawn), drawn)]
    obs, info = venv.reset(options={"scenarios": scenarios})                             # line 20
    steps, ended = [], np.zeros(venv.num_envs, bool)    # per step, what the running rows did; terminated
    while venv.running.any():
        playing = np.flatnonzero(venv.running)                                   # the R rows still running
        row_generators = [generators[b] for b in playing]
        m_obs = torch.as_tensor(obs["master"][playing])                          # (R, 4 * N_max)
        m_action, m_log_prob, m_value = master.act(m_obs, generator=row_generators)  # Eq. 5
        z = proto_plan(master, m_obs, use_master, action=m_action)               # (R, d)
        w_obs = worker.observe(obs["workers"][playing], z[:, None], m_obs[:, None])  # Eq. 4
        actions, w_log_probs, w_values = worker.act(w_obs, generator=row_generators)  # (R, k), Eq. 6
        step_actions = np.zeros((venv.num_envs, k), int)
        step_actions[playing] = actions.numpy()
        obs, reward, terminated, truncated, info = venv.step(step_actions)
        steps.append(dict(playing=playing, m_obs=m_obs.numpy(), m_action=m_action.numpy(),
                          m_reward=reward["master"][playing], m_value=m_value.numpy(), m_log_prob=m_log_prob.numpy(),
                          w_obs=w_obs.numpy(), actions=actions.numpy(), w_reward=reward["workers"][playing],
                          w_value=w_values.numpy(), w_log_prob=w_log_probs.numpy(), active=info["active"][playing],
                          last=(info["arrived"] | info["crashed"])[playing]))       # a learner's terminal step
        ended[playing] = terminated[playing]
    m_obs = torch.as_tensor(obs["master"])                                       # every episode's s_T
    with torch.no_grad():
        last_master = master.value(m_obs)
        z_mean = proto_plan(master, m_obs, use_master)
        last_workers = worker.value(worker.observe(obs["workers"], z_mean[:, None], m_obs[:, None]))
    seen = []
    for b, path in enumerate(episode_paths(steps, venv.num_envs)):
        m_returns = discounted_returns(path["m_reward"], reward_scale["master"].gamma)
        w_returns = discounted_returns(path["w_reward"], reward_scale["workers"].gamma, path["active"])
        seen.append({"master": m_returns.tolist() if reward_scale["master"].enabled else [],
                     "workers": w_returns[path["active"]].tolist() if reward_scale["workers"].enabled else []})
        bootstrap = lambda value: 0.0 if ended[b] else value.item()    # V(s_T) when cut at the time limit
        if buffers[b]["master"] is not None:
            buffers[b]["master"].extend(path["m_obs"], path["m_action"], reward_scale["master"](path["m_reward"]),
                                        path["m_value"], path["m_log_prob"])
            buffers[b]["master"].finish_path(bootstrap(last_master[b]), terminated=bool(ended[b]))
        w_rewards = reward_scale["workers"](path["w_reward"])
        for i in range(k) if buffers[b]["workers"] is not None else ():
            on, buffer = path["active"][:, i], buffers[b]["workers"][i]          # the steps learner i drove
            if on.any():
                buffer.extend(path["w_obs"][on, i], path["actions"][on, i], w_rewards[on, i],
                              path["w_value"][on, i], path["w_log_prob"][on, i])
                last = path["last"][on, i][-1]                                  # arrived or crashed
                buffer.finish_path(0.0 if last else bootstrap(last_workers[b, i]), terminated=bool(last or ended[b]))
    return [E.episode_stats({key: value[b] for key, value in info.items()}) for b in range(venv.num_envs)], seen


def episode_paths(steps, width):
    """run_episodes' steps as each episode's own: per episode, each quantity over the T_b steps
    it played, (T_b, ...) (an episode plays from the first step until it ends)."""
    played = np.zeros(width, int)
    full = {key: np.zeros((len(steps), width, *np.shape(value)[1:]), np.asarray(value).dtype)
            for key, value in steps[0].items() if key != "playing"}     # (T, width, ...), zero where not playing
    for t, step in enumerate(steps):
        played[step["playing"]] += 1
        for key, array in full.items():
            array[t, step["playing"]] = step[key]
    return [{key: array[:played[b], b] for key, array in full.items()} for b in range(width)]


def discounted_returns(rewards, gamma, active=None):
    """G_t = gamma * G_{t-1} + r_t from G = 0 after each step of one path (what RewardScale takes
    in). rewards: (T,) or (T, k); active: (T, k), the steps each learner drove."""
    returns, g = np.zeros_like(rewards, dtype=np.float64), np.zeros(np.shape(rewards)[1:])
    for t in range(len(rewards)):
        g = g * gamma + rewards[t] if active is None else np.where(active[t], g * gamma + rewards[t], g)
        returns[t] = g
    return returns


# --- Algorithm 1 -----------------------------------------------------------------------------------
class Trainer:
    """What Algorithm 1 carries from batch to batch (lines 1-4): the networks, their Adam
    optimizers, the reward scales, the PPO shuffle generator and the counters, in a run folder.
    The global RNGs are seeded once (torch's draws the initial weights) and never drawn again:
    every episode samples from its own streams (episode_streams)."""

    def __init__(self, cfg, resume=False):
        torch.set_num_threads(1)   # tiny MLPs: one thread is fastest and steadiest
        self.cfg = cfg
        seed_everything(cfg.seed)
        self.master, self.worker = self.make_networks()
        self.reward_scale = {m: RewardScale(cfg.gamma, cfg.reward_norm) for m in ("master", "workers")}
        self.envs = {"phase1": self.make_env(1), "phase2": self.make_env(cfg.learners)}
        adam = lambda net: torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps)
        self.master_opt, self.worker_opt = adam(self.master), adam(self.worker)
        self.generator = torch.Generator().manual_seed(cfg.seed)     # the PPO minibatch shuffles
        self.ahead = PlayAhead(self)           # the batch played ahead (cfg.play_ahead)
        self.run = Run(cfg, self, resume)      # the run folder, the counters and the checkpoint

    def make_networks(self):
        return make_networks(dataclasses.asdict(self.cfg))

    def make_env(self, learners):
        return E.IntersectionEnv(S.configurations(), learners, self.cfg.master_reward)

    def state_dict(self):
        return {"master": self.master.state_dict(), "worker": self.worker.state_dict(),
                "reward_scale": {k: v.stats.state_dict() for k, v in self.reward_scale.items()},
                "master_opt": self.master_opt.state_dict(), "worker_opt": self.worker_opt.state_dict()}

    def load_state_dict(self, state):
        for name in ("master", "worker", "master_opt", "worker_opt"):
            getattr(self, name).load_state_dict(state[name])
        for k, v in self.reward_scale.items():
            v.stats.load_state_dict(state["reward_scale"][k])

    def play(self, phase, episodes, learn_master, learn_workers, scenarios=None):
        """Lines 6-8 for the episode numbers `episodes` of `phase`: ExecuteEpisode for each, with
        its trajectory in fresh buffers (line 2) for the modules that learn, cfg.lockstep at a time
        (lockstep_env). Returns, per episode, its statistics, a batch per learning module (None for
        the other) and the returns it saw."""
        cfg, env, results = self.cfg, self.envs[phase], []
        for start in range(0, len(episodes), cfg.lockstep):
            chunk = episodes[start:start + cfg.lockstep]
            new = lambda: RolloutBuffer(cfg.gamma, cfg.gae_lambda)
            buffers = [{"master": new() if learn_master else None,
                        "workers": [new() for _ in range(env.n_learners)] if learn_workers else None} for _ in chunk]
            stats, seen = run_episodes(self.lockstep_env(env, len(chunk)), self.master, self.worker, buffers,
                                       [episode_streams(cfg.seed, n) for n in chunk], self.reward_scale, cfg.master,
                                       scenarios and scenarios[start:start + cfg.lockstep])
            results += [{"stats": st, "seen": sn, "master": None if b["master"] is None else b["master"].get(),
                         "workers": None if b["workers"] is None else concat_batches([w.get() for w in b["workers"]
                                                                                      if len(w)])}
                        for st, sn, b in zip(stats, seen, buffers)]
        return results

    def lockstep_env(self, env, width):
        """`width` of env's episodes at once: its configurations, k and rewards, each played once, on
        the vector env, or on env.Lockstep's highway-env simulations where vector_env.py is absent."""
        if V is None:
            return E.Lockstep(env.scenarios, env.n_learners, width, env.master_reward)
        return V.VectorIntersectionEnv(env.scenarios, env.n_learners, width, env.master_reward,
                                       autoreset_mode=V.AutoresetMode.DISABLED)

    def update(self, episodes, phase, cycle):
        """UpdatePPO (lines 14, 16, 18) on the batch of each learning module: PPO on the Master's
        steps, and on the Workers' merged (one shared network, §3.6). Then the running observation
        and reward statistics take in the batch (acted on and learned from with the same ones).
        Logs a line of updates.jsonl: PPO's diagnostics, and the Master's deterministic z."""
        cfg, progress = self.cfg, self.run.progress
        batch = {m: None if episodes[0][m] is None else concat_batches([e[m] for e in episodes])
                 for m in ("master", "workers")}
        seen = {m: [g for e in episodes for g in e["seen"][m]] for m in ("master", "workers")}
        progress["updates"] += 1
        row = {"update": progress["updates"], "episode": progress["episode"], "phase": phase, "cycle": cycle}
        for module, prefix, net, optimizer in (("master", "master", self.master, self.master_opt),
                                               ("workers", "worker", self.worker, self.worker_opt)):
            if batch[module] is None:
                continue
            obs = batch[module]["obs"]
            with torch.no_grad():
                z_mean = net(obs) if module == "master" else None   # (N, d) the tanh means
            stats = self.ppo(module, net, optimizer, batch[module])
            if cfg.obs_norm:
                net.obs_norm.update(obs if module == "master" else obs[:, :net.features])
            self.reward_scale[module].update(seen[module])
            row.update({f"{prefix}/{k}": v for k, v in stats.items()})
            if module == "master":
                row.update({"master/z_abs_mean": z_mean.abs().mean().item(),
                            "master/z_spread": z_mean.std(0).mean().item() if len(z_mean) > 1 else 0.0,
                            "master/log_std": net.log_std.mean().item()})
        self.run.log.update(row)

    def ppo(self, module, net, optimizer, batch, **settings):
        """ppo_update on one module's batch with the run's settings (those in `settings` instead)."""
        cfg = self.cfg
        return ppo_update(net, optimizer, batch, **{**dict(
            n_epochs=cfg.n_epochs, batch_size=cfg.batch_size, clip_range=cfg.clip_range, vf_coef=cfg.vf_coef,
            ent_coef=cfg.ent_coef, max_grad_norm=cfg.max_grad_norm, generator=self.generator), **settings})


class PlayAhead:
    """The batch after the current one, started before the current batch's PPO update (cfg.play_ahead,
    ours): it plays with the parameters from before that update, so the modules act one update
    behind the learner, as the actors of IMPALA and APPO do, and PPO's ratio to the log-probabilities
    they stored corrects for it. With cfg.cores = 2 a forked copy of the trainer plays it on the
    second core while this process learns; with 1 it plays at once, here: the same numbers, since
    Trainer.play reads nothing but the state it is given. The state it started from goes into
    checkpoint.pt (`state`), so a resumed run plays the batch again from it."""

    def __init__(self, trainer):
        self.trainer, self.state, self.played, self.child = trainer, None, None, None
        self.cpu_seconds = 0.0      # the second process's, since this one started (Run counts them)

    def start(self, *batch):
        """Start trainer.play(*batch) from the trainer's state as it is now."""
        self.state = copy.deepcopy(self.trainer.state_dict())
        if self.trainer.cfg.cores == 1:
            self.played = self.trainer.play(*batch)
        else:
            self.connect().send_bytes(self.pack((self.state, batch)))

    def take(self, *batch):
        """The episodes of `batch`: the batch started ahead (or, after --resume, played again from
        the state it started from), else played now."""
        if self.state is None:
            return self.trainer.play(*batch)
        if self.played is None and self.child is not None:
            ok, self.played, cpu = pickle.loads(self.child[1].recv_bytes())
            self.cpu_seconds += cpu
            if not ok:
                raise self.played
        if self.played is None:                                          # resumed: play it again
            now = copy.deepcopy(self.trainer.state_dict())
            self.trainer.load_state_dict(self.state)
            self.played = self.trainer.play(*batch)
            self.trainer.load_state_dict(now)
        episodes, self.state, self.played = self.played, None, None
        return episodes

    class Pickler(pickle.Pickler):
        """Tensors as NumPy arrays: pickled a hundred times faster than many small tensors, the same bits back."""

        def reducer_override(self, x):
            return (torch.from_numpy, (x.numpy(),)) if isinstance(x, torch.Tensor) else NotImplemented

    @classmethod
    def pack(cls, thing):
        """`thing` as bytes for the pipe."""
        buffer = io.BytesIO()
        cls.Pickler(buffer, pickle.HIGHEST_PROTOCOL).dump(thing)
        return buffer.getvalue()

    def connect(self):
        """The second process (forked once, at the first batch it plays) and this end of its pipe."""
        if self.child is None:
            here, there = multiprocessing.Pipe()
            process = multiprocessing.get_context("fork").Process(target=self.serve, args=(there,), daemon=True)
            process.start()
            self.child = (process, here)
        return self.child[1]

    def serve(self, connection):
        """The second process: play each batch it is sent from the state sent with it, send it back."""
        signal.signal(signal.SIGINT, signal.SIG_IGN)          # Ctrl-C is the first process's to handle
        torch.set_num_threads(1)
        while True:
            state, batch = pickle.loads(connection.recv_bytes())
            start = time.process_time()
            try:
                self.trainer.load_state_dict(state)
                answer = (True, self.trainer.play(*batch))
            except Exception as error:
                answer = (False, error)
            connection.send_bytes(self.pack((*answer, time.process_time() - start)))

    def close(self):
        """End the second process, if there is one (train: at the end of the run, or on Ctrl-C)."""
        if self.child is not None:
            self.child[0].terminate()
            self.child[0].join()
            self.child = None


def which_modules_learn(cycle):
    """(update the Master?, update the Workers?) in `cycle`: Algorithm 1, lines 13-19."""
    if cycle == 0:
        return True, True       # Joint
    elif cycle % 2 == 0:
        return True, False      # Master only
    else:
        return False, True      # Workers only


def joint(cycle):
    """Both modules learn in every cycle, as in cycle 0: Phase 1 (§3.7.1) and --schedule joint (ours)."""
    return True, True


def algorithm_1(trainer, phase, cycles, episodes_per_cycle, schedule=which_modules_learn, converged=None):
    """Alternating Master-Worker training (MAPS §3.7, Algorithm 1 / alg:joint-training).

    Each cycle plays `episodes_per_cycle` episodes of `phase` ("phase1": one learner, "phase2":
    cfg.learners), cfg.episodes_per_update at a time (App. A: "Every 2 Episodes"; as printed,
    Algorithm 1 updates after every episode), logs each and runs UpdatePPO on the modules that
    `schedule(cycle)` names after every batch. cycles: the cycle numbers to run (a resumed run
    starts mid-way, at progress["stage_episodes"]). converged(successes) -> bool, Phase 1's
    criterion, is checked episode by episode once a batch is back; the episodes after the first
    that meets it are dropped, unlogged and unlearned from, as if checked while playing. The
    comments are Algorithm 1's line numbers (lines 1-4: Trainer; line 20, E.Reset(), opens each
    run_episodes).
    """
    cfg, run = trainer.cfg, trainer.run
    progress = run.progress
    for cycle in cycles:                                                        # line 5
        learn_master, learn_workers = schedule(cycle)
        learn_master = learn_master and cfg.master         # --no-master (ours): the Master never learns
        run.announce(phase, cycle, learn_master, learn_workers)
        stop = False
        while progress["stage_episodes"] < episodes_per_cycle and not stop:     # line 6, a batch at a time
            first = progress["episode"] + 1
            size = min(cfg.episodes_per_update, episodes_per_cycle - progress["stage_episodes"])
            with run.playing():
                episodes = trainer.ahead.take(phase, range(first, first + size), learn_master, learn_workers)  # 7-8
            for n, episode in enumerate(episodes):
                run.log_episode(phase, cycle, episode["stats"])               # lines 9-12: c and S
                if converged is not None:
                    progress["successes"].append(episode["stats"]["success"])
                    stop = converged(progress["successes"])
                    if stop:
                        episodes = episodes[:n + 1]
                        break
            left = episodes_per_cycle - progress["stage_episodes"]
            if cfg.play_ahead and left and not stop:        # the next batch, before this one's update (ours)
                trainer.ahead.start(phase, range(first + size, first + size + min(cfg.episodes_per_update, left)),
                                    learn_master, learn_workers)
            trainer.update(episodes, phase, cycle)                               # lines 13-19
        if converged is not None:          # how long Phase 1 ran and whether it converged (summary.json)
            progress.update(phase1_episodes=progress["stage_episodes"], phase1_converged=stop)
        run.end_stage()


def phase1(trainer):
    """Phase 1 of the incremental protocol (§3.7.1): "Train with 1 learning agent until
    convergence": one joint cycle (logged as cycle -1), stopped once the success rate over the
    last cfg.phase1_window episodes reaches cfg.phase1_target, or after cfg.phase1_max_episodes
    (the paper gives neither criterion nor budget: both are ours)."""
    cfg = trainer.cfg

    def converged(successes):
        window = successes[-cfg.phase1_window:]
        return len(successes) >= cfg.phase1_window and bool(np.mean(window) >= cfg.phase1_target)
    algorithm_1(trainer, "phase1", [-1], cfg.phase1_max_episodes, joint, converged)
    trainer.run.shorten(cfg.phase1_max_episodes - trainer.run.progress["phase1_episodes"])   # the bar's total


def train(cfg, resume=False, make_trainer=Trainer):
    """The protocol: Phase 1 (if cfg.phase1), then Algorithm 1 with cfg.learners learners, into the
    run folder cfg.out (resume: from its checkpoint). Returns summary.json's content."""
    trainer = make_trainer(cfg, resume)
    progress = trainer.run.progress
    phase1_episodes = progress["phase1_episodes"] if progress["stage"] else cfg.phase1_max_episodes
    with trainer.run.going(cfg.phase1 * phase1_episodes + cfg.cycles * cfg.episodes_per_cycle), \
            contextlib.closing(trainer.ahead):
        if cfg.phase1 and progress["stage"] == 0:
            phase1(trainer)
        schedule = which_modules_learn if cfg.schedule == "alternate" else joint
        algorithm_1(trainer, "phase2", range(progress["stage"] - int(cfg.phase1), cfg.cycles), cfg.episodes_per_cycle,
                    schedule)
    return trainer.run.summary


# === The plumbing: the command line, the run folder, checkpoints (not the paper's; skip it) ========
class InputError(SystemExit):
    """Bad input: one line, `error: <reason>`, never a traceback (an entry_point exits 2 on it)."""

    def __init__(self, reason):
        super().__init__(f"error: {reason}")
        self.reason = reason

    def __reduce__(self):                  # so it crosses process pools as it was raised
        return type(self), (self.reason,)


def fail(reason):
    raise InputError(reason)


def entry_point(main):
    """main(argv) as a command: an InputError or OSError (a full disk) is one line on stderr and
    exit status 2; Ctrl-C one line and 130. Any other exception is a bug and keeps its traceback."""
    @functools.wraps(main)
    def run(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except InputError as e:
            print(e.code, file=sys.stderr)
            raise SystemExit(2) from None
        except OSError as e:
            print(f"error: {e.strerror or e}{': ' + str(e.filename) if e.filename else ''}", file=sys.stderr)
            raise SystemExit(2) from None
        except KeyboardInterrupt:
            print("\ninterrupted", file=sys.stderr)
            raise SystemExit(130) from None
    return run


class Parser(argparse.ArgumentParser):
    """argparse with whole flag names only (`--proto 8` is not `--proto-dim 8`) and one-line errors."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **{"allow_abbrev": False, **kwargs})

    def error(self, message):
        raise InputError(message)


class ConfigError(ValueError):
    """A setting a Config does not take: `field` (None for a check between fields) and `problem`."""

    def __init__(self, field, problem):
        super().__init__(field, problem)
        self.field, self.problem = field, problem

    def __str__(self):
        return f"--{self.field.replace('_', '-')} {self.problem}" if self.field else self.problem


KINDS = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def problem(value, kind, within=None, choices=None):
    """Why `value` cannot be a setting of type `kind` in the interval `within` ("[1, inf)", "(0, 1]")
    or among `choices`; None if it can. An int is a float too; a bool is no number."""
    if isinstance(value, bool) != (kind is bool) or not isinstance(value, (int, float) if kind is float else kind):
        return f"must be {KINDS[kind]}, got {value!r}"
    if kind is float and not math.isfinite(value):
        return f"must be a finite number, got {value!r}"
    if within is not None:
        low, high = (float(x) for x in within[1:-1].split(","))
        closed_low, closed_high = within[0] == "[", within[-1] == "]"
        if not ((low <= value if closed_low else low < value) and (value <= high if closed_high else value < high)):
            bound = f"{'>=' if closed_low else '>'} {low:g}" if high == math.inf and low > -math.inf else f"in {within}"
            return f"must be {bound}, got {value!r}"
    if choices is not None and value not in choices:
        return f"must be one of {', '.join(map(str, choices))}, got {value!r}"
    return None


def validate(config, checks=()):
    """Each field of a Config dataclass against its option, then `checks`, (ok, message) pairs
    that relate fields: ConfigError for the first that fails."""
    for f in dataclasses.fields(config):
        why = problem(getattr(config, f.name), type(f.default), f.metadata.get("within"), f.metadata.get("choices"))
        if why:
            raise ConfigError(f.name, why)
    for ok, message in checks:
        if not ok:
            raise ConfigError(None, message)


def number(kind, within):
    """An argparse type for a plain flag, checked as validate checks a field."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {kind.__name__} value: {text!r}") from None
        why = problem(value, kind, within)
        if why:
            raise argparse.ArgumentTypeError(why)
        return value
    return parse


def nonempty(text):
    """An argparse type: an empty string flag (`--out ''`) is a mistake, not a default."""
    if text == "":
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def check_folder(path, flag):
    """`flag PATH` names a folder that is, or can be made, writable. Writes nothing."""
    where = os.path.abspath(path)
    while not os.path.exists(where):
        where = os.path.dirname(where)
    if not os.path.isdir(where):
        fail(f"{flag} {path}: {where} is a file, not a folder")
    if not os.access(where, os.W_OK | os.X_OK):
        fail(f"{flag} {path}: {where} is not writable")


def add_config_flags(parser, cls, defaults=None, groups=None):
    """One --kebab-case flag per field of `cls` (a bool: --flag / --no-flag), under the headings of
    `groups` ({title: its first field}). A flag not given is absent from the parsed namespace;
    --help shows `defaults` (a preset's values) where they name the field, else the field's."""
    defaults, groups, target = defaults or {}, groups or {}, parser
    starts = {field: title for title, field in groups.items()}
    for f in dataclasses.fields(cls):
        if f.name in starts:
            target = parser.add_argument_group(starts[f.name])
        value = defaults.get(f.name, f.default)
        shown = f" (default: {value})" if value != "" else ""
        kwargs = dict(default=argparse.SUPPRESS, help=(f.metadata["help"] + shown).replace("%", "%%"))
        if isinstance(f.default, bool):
            kwargs["action"] = argparse.BooleanOptionalAction
        elif isinstance(f.default, str):
            kwargs.update(type=nonempty, choices=f.metadata.get("choices"))
        else:
            kwargs["type"] = type(f.default)
        target.add_argument("--" + f.name.replace("_", "-"), **kwargs)


# --- the run folder: what a run writes, never half a file ------------------------------------------
RUN_FILES = ("summary.json", "evaluation.json", "curves.png", "pretrain.csv", "checkpoint.pt", "config.json",
             "episodes.csv", "updates.jsonl")       # summary.json first: a run without one is unfinished
CSV_FIELDS = ["episode", "phase", "cycle", "scenario", "success", "collision", "reward",
              "master_reward", "travel_time", "steps"]


def check_out(out, force=False):
    """InputError unless a new run may be written into `out`: a folder that holds anything is
    refused unless `force`, and it must be (or be made in) a writable folder. Writes nothing."""
    if os.path.isdir(out) and os.listdir(out) and not force:
        finished, started = (os.path.isfile(os.path.join(out, f)) for f in ("summary.json", "checkpoint.pt"))
        held = "a finished run" if finished else "an unfinished run" if started else "files"
        resume = f", --resume {out} continues it" if started and not finished else ""
        fail(f"--out {out} already holds {held} (--force overwrites it{resume})")
    check_folder(out, "--out")


def start_run(out, resume=False):
    """Mark `out` unfinished before a run writes: summary.json goes first, and for a new run every
    file an earlier run wrote there."""
    os.makedirs(out, exist_ok=True)
    for name in RUN_FILES[:1] if resume else RUN_FILES:
        with contextlib.suppress(FileNotFoundError):
            os.remove(os.path.join(out, name))


def seed_everything(seed):
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def atomic_write(path, write, binary=False):
    """Write through a temporary file and os.replace: `path` is never half written, and a write
    that fails (a full disk) leaves it as it was and no temporary file behind."""
    tmp = f"{path}.tmp"
    try:
        with open(tmp, "wb" if binary else "w") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        if isinstance(e, OSError) and not e.filename:
            raise OSError(e.errno, e.strerror, path) from None      # say which file could not be written
        raise


class RunLog:
    """episodes.csv and updates.jsonl, appended and flushed line by line; on resume cut back to what
    the checkpoint had seen (InputError if they hold fewer). `bar`, when set, is a tqdm bar that
    each episode advances, showing the success and collision rates of the last 20."""

    def __init__(self, out, episodes=None, updates=None):
        self.episodes_path, self.updates_path = f"{out}/episodes.csv", f"{out}/updates.jsonl"
        if episodes is None:
            atomic_write(self.episodes_path, lambda f: csv.writer(f).writerow(CSV_FIELDS))
            atomic_write(self.updates_path, lambda f: None)
        else:
            self.truncate(episodes, updates)
        self.n_episodes, self.n_updates = episodes or 0, updates or 0
        self.csv_file = open(self.episodes_path, "a", newline="")
        self.csv = csv.DictWriter(self.csv_file, CSV_FIELDS)
        self.jsonl = open(self.updates_path, "a")
        self.recent, self.bar = [], None

    def truncate(self, episodes, updates):
        logs = []
        for path, header, keep, what in ((self.episodes_path, 1, episodes, "episodes"),
                                         (self.updates_path, 0, updates, "updates")):
            try:
                with open(path, "rb") as f:    # bytes: keep the csv module's line endings
                    lines = f.readlines()
            except OSError as e:
                fail(f"cannot resume: {path}: {e.strerror}")
            if len(lines) < header + keep:
                fail(f"cannot resume: {path} holds {max(len(lines) - header, 0)} {what}, fewer than the {keep} "
                     "its checkpoint has seen (--force starts the run over)")
            logs.append((path, lines[:header + keep]))
        for path, lines in logs:
            atomic_write(path, lambda f: f.writelines(lines), binary=True)

    def episode(self, row):
        self.csv.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self.csv_file.flush()
        self.n_episodes += 1
        self.recent = (self.recent + [row])[-20:]
        if self.bar is not None:
            sr, cr = (np.mean([r[key] for r in self.recent]) for key in ("success", "collision"))
            self.bar.set_postfix_str(f"{row['phase']} cycle {max(row['cycle'], 0)} SR20 {sr:.2f} CR20 {cr:.2f}")
            self.bar.update()

    def update(self, row):
        self.jsonl.write(json.dumps(row) + "\n")
        self.jsonl.flush()
        self.n_updates += 1

    def close(self):
        self.csv_file.close()
        self.jsonl.close()


# --- checkpoints: written atomically, loaded with weights_only, every error one line ---------------
def save_checkpoint(out, state):
    """out/checkpoint.pt; `state` holds only tensors, numbers, strings and containers of them."""
    data = io.BytesIO()           # serialized first, so a full disk is an OSError, not torch's RuntimeError
    torch.save(state, data)
    atomic_write(f"{out}/checkpoint.pt", lambda f: f.write(data.getbuffer()), binary=True)


class CheckpointError(InputError):
    """A run folder without a usable checkpoint: one line."""


BEFORE = {"lockstep": 1}         # a setting an older config lacks: the value its run played with
DROPPED = ("processes", "workers")   # settings older configs have that changed no number


def load_checkpoint(run_dir, algo="maps", needs=(), config=Config):
    """The checkpoint dict of a run folder written by `algo` (a MAPS run names none), loaded with
    weights_only, whose config holds `needs` and is a valid `config` (a Config dataclass, by default
    train.Config for a MAPS run and none for another method's; missing settings take its defaults;
    None: not checked). CheckpointError, one line, otherwise."""
    path = os.path.join(run_dir, "checkpoint.pt")
    name = "MAPS" if algo == "maps" else algo
    unusable = lambda why: CheckpointError(f"{path} is not a usable {name} checkpoint: {why}")
    if not os.path.isfile(path):
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError) as e:   # never torch's advice on pickles
        raise unusable(type(e).__name__) from None
    if not isinstance(state, dict) or not isinstance(state.get("config"), dict):
        raise unusable("it holds no config")
    settings = state["config"] = {k: v for k, v in state["config"].items() if k not in DROPPED}
    config = None if algo != "maps" and config is Config else config
    if settings.get("algo", "maps") != algo:
        raise CheckpointError(f"{path} is not a {name} checkpoint (its config says {settings.get('algo', 'maps')})")
    missing = [k for k in needs if k not in settings]
    if config is not None:
        fields = {f.name for f in dataclasses.fields(config)}
        settings.update({k: v for k, v in BEFORE.items() if k in fields and k not in settings})
        unknown = [k for k in settings if k not in fields | {"algo"}]
        if unknown:
            raise unusable(f"its config has an unknown setting {unknown[0]!r}")
    if missing:
        raise unusable(f"its config has no {missing[0]!r}")
    try:
        config is None or config(**{k: v for k, v in settings.items() if k != "algo"})
    except ConfigError as e:
        raise unusable(f"its config's {e.field} {e.problem}" if e.field else e.problem) from None
    return state


@contextlib.contextmanager
def checkpoint_fits(run_dir, what="is not a usable MAPS checkpoint"):
    """Around loading a checkpoint's pieces: one that is missing or does not fit is a
    CheckpointError, `<path> <what>: <the telling line>`."""
    try:
        yield
    except (RuntimeError, KeyError, TypeError, ValueError, IndexError) as e:
        if isinstance(e, KeyError):
            reason = f"it holds no {e.args[0]!r}"
        else:
            lines = str(e).strip().splitlines() or [type(e).__name__]
            reason = next((l.strip() for l in lines if "size mismatch" in l), lines[0].strip())
        raise CheckpointError(f"{os.path.join(run_dir, 'checkpoint.pt')} {what}: {reason}") from None


def resumed_config(run_dir, cls, algo="maps", given=()):
    """The Config `cls` of the run in run_dir for `--resume DIR` (out = run_dir); --resume takes no
    other flag (`given`), and a run with settings `cls` lacks is another command's."""
    if given:
        fail(f"--resume continues a run with its own config; drop --{next(iter(given)).replace('_', '-')}")
    try:
        config = load_checkpoint(run_dir, algo, config=None)["config"]
        if set(config) - {f.name for f in dataclasses.fields(cls)} - {"algo"}:
            fail(f"--resume: {run_dir} was trained with research settings: continue it with "
                 f"python -m research.train --resume {run_dir}")
        config = load_checkpoint(run_dir, algo, config=cls)["config"]
    except CheckpointError as e:
        fail(f"--resume: {e.reason}")
    return cls(**{**{k: v for k, v in config.items() if k != "algo"}, "out": run_dir})


def make_networks(cfg):
    """The paper's Master and Worker (maps.py) as a run's config (a dict: config.json) sizes them."""
    master = Master(n_max=E.N_MAX, proto_dim=cfg["proto_dim"], log_std_init=cfg.get("log_std_init", 0.0),
                    obs_norm=cfg.get("obs_norm", False))
    return master, Worker(proto_dim=cfg["proto_dim"], obs_norm=cfg.get("obs_norm", False))


# --- a training run's folder, counters and checkpoint ------------------------------------------
class Run:
    """The plumbing around a MAPS training run (train.Trainer): its run folder, its counters
    (`progress`), checkpoint.pt and --resume, the progress bar and where the time goes.

    - new: writes config.json, empty logs and a first checkpoint; resume: loads checkpoint.pt into
      the trainer and cuts the logs back to it;
    - `playing()` around each batch's episodes: saves first when cfg.checkpoint_seconds have passed
      since the last save, and counts the time as playing; checkpoint.pt is also written after
      every stage (Phase 1, a cycle: `end_stage`);
    - `going(total)`: the progress bar around the training loop; Ctrl-C keeps the last checkpoint
      and ends with one line; at the end summary.json and curves.png (`summary`).
    """

    def __init__(self, cfg, trainer, resume=False):
        if not resume:
            check_out(cfg.out, cfg.force)
        self.cfg, self.trainer = cfg, trainer
        # stage: how many of Phase 1 (if any), the cycles (or the imitation) are done; stage_episodes:
        # how many episodes of the next are; successes: theirs, in Phase 1 (its criterion reads them)
        self.progress = {"stage": 0, "stage_episodes": 0, "successes": [], "episode": 0, "phase1_episodes": 0,
                         "phase1_converged": False, "updates": 0, "sim_seconds": 0.0, "learn_seconds": 0.0,
                         "wall_seconds": 0.0, "cpu_seconds": 0.0}
        self.started = self.saved = self.learning = time.perf_counter()
        self.cpu_started = time.process_time()     # this process's CPU (user + system), for cpu_seconds
        self.saved_episode, self.bar, self.summary = 0, None, None
        if resume:
            state = load_checkpoint(cfg.out, config=type(cfg))
            with checkpoint_fits(cfg.out, "cannot be resumed"):
                self.load_state_dict(state)
            self.log = RunLog(cfg.out, self.progress["episode"], self.progress["updates"])   # refuses cut logs
            start_run(cfg.out, resume=True)
        else:
            start_run(cfg.out)
            atomic_write(f"{cfg.out}/config.json", lambda f: json.dump(dataclasses.asdict(cfg), f, indent=1))
            self.log = RunLog(cfg.out)
            self.save()

    # --- the checkpoint
    def state_dict(self):
        """checkpoint.pt's content: the config, the trainer's state, the counters and the PPO
        generator. Python's, NumPy's and torch's global RNGs are seeded (torch's draws the initial
        weights) but never drawn in training."""
        return {"config": dataclasses.asdict(self.cfg), **self.trainer.state_dict(), "progress": dict(self.progress),
                "rng": {"ppo": self.trainer.generator.get_state()}, "ahead": self.trainer.ahead.state}

    def load_state_dict(self, state):
        if "stage_episodes" not in state["progress"]:
            raise CheckpointError(f"{self.cfg.out}/checkpoint.pt was written before each episode had its own random "
                                  "streams: it cannot be resumed, train it again")
        self.trainer.load_state_dict(state)
        self.progress = dict(state["progress"])
        self.trainer.generator.set_state(state["rng"]["ppo"])
        self.trainer.ahead.state = state.get("ahead")       # None: no batch was played ahead
        self.started = time.perf_counter() - self.progress["wall_seconds"]
        self.cpu_started = time.process_time() - self.progress.get("cpu_seconds", 0.0)   # 0 for a checkpoint without cpu_seconds
        self.saved_episode = self.progress["episode"]

    def save(self):
        """Write checkpoint.pt (a run resumes after its last PPO update saved)."""
        self.progress["wall_seconds"] = time.perf_counter() - self.started
        self.progress["cpu_seconds"] = time.process_time() - self.cpu_started + self.trainer.ahead.cpu_seconds
        save_checkpoint(self.cfg.out, self.state_dict())
        self.saved, self.saved_episode = time.perf_counter(), self.progress["episode"]

    def learned(self):
        """Count the time since the last batch came back as learning (its logging and update)."""
        now = time.perf_counter()
        self.progress["learn_seconds"] += now - self.learning
        self.learning = now

    def end_stage(self):
        """Phase 1, a cycle or the imitation is done: count it and save."""
        self.learned()
        self.progress.update(stage=self.progress["stage"] + 1, stage_episodes=0, successes=[])
        self.save()

    # --- the episodes
    @contextlib.contextmanager
    def playing(self):
        """Around the playing of a batch (Algorithm 1, lines 6-8): save first if it is due (between
        two batches), and count the time as playing."""
        self.learned()
        if time.perf_counter() - self.saved >= self.cfg.checkpoint_seconds:
            self.save()
        start = time.perf_counter()
        yield
        self.learning = time.perf_counter()
        self.progress["sim_seconds"] += self.learning - start

    def log_episode(self, phase, cycle, stats):
        """Count and log one played episode (a row of episodes.csv: Algorithm 1's c and S)."""
        self.progress["episode"] += 1
        self.progress["stage_episodes"] += 1
        self.log.episode({"episode": self.progress["episode"], "phase": phase, "cycle": cycle, **stats})

    # --- the screen
    def announce(self, phase, cycle, learn_master, learn_workers):
        """Name the stage that starts, on the progress bar's line: "cycle 1: Workers"."""
        learns = {(True, True): "joint", (True, False): "Master", (False, True): "Workers"}.get(
            (learn_master, learn_workers), "nothing learns")
        text = f"Phase 1 (1 learner): {learns}" if phase == "phase1" else f"cycle {cycle}: {learns}"
        if self.bar is not None and not self.bar.disable:
            self.bar.set_description(text)
            tqdm.write(text, file=sys.stderr)

    def shorten(self, episodes):
        """The bar's total, less the episodes a stage did not need (Phase 1 that converged early)."""
        if self.bar is not None:
            self.bar.total -= episodes

    @contextlib.contextmanager
    def going(self, total):
        """Around the training loop: the progress bar (`total` episodes); Ctrl-C ends the run with
        one line naming its checkpoint and exit status 130; then summary.json and curves.png."""
        self.bar = self.log.bar = tqdm(total=total, initial=self.progress["episode"], disable=not self.cfg.progress,
                                       dynamic_ncols=True)
        try:
            yield self
        except KeyboardInterrupt:
            self.bar.close()
            self.log.close()
            print(f"\ninterrupted: {self.cfg.out}/checkpoint.pt holds the first {self.saved_episode} episodes; "
                  f"continue with --resume {self.cfg.out}", file=sys.stderr)
            raise SystemExit(130)
        self.bar.close()
        self.log.close()
        self.summary = summarize(self.cfg.out, self.progress)
        atomic_write(f"{self.cfg.out}/summary.json", lambda f: json.dump(self.summary, f, indent=1))
        plot_curves(self.cfg.out)


# --- after the run: summary.json and curves.png ----------------------------------------------------
def read_episodes(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def success_rate(rows, last):
    """The share of successes over the last `last` training episodes of episodes.csv's `rows`:
    Phase 2's (or the imitation's), or Phase 1's where there are none. None without episodes."""
    train = [r for r in rows if r["phase"] != "phase1"] or [r for r in rows if r["phase"] == "phase1"]
    chunk = train[-last:]
    return float(np.mean([int(r["success"]) for r in chunk])) if chunk else None


def summarize(out, progress):
    """summary.json's content: episode and collision counts (Algorithm 1's c, line 10), the
    success rate of the last 100 training episodes, and where the time went (wall seconds, the
    training process's CPU seconds, playing and learning)."""
    rows = read_episodes(f"{out}/episodes.csv")
    p1 = [r for r in rows if r["phase"] == "phase1"]
    p2 = [r for r in rows if r["phase"] != "phase1"]      # Phase 2, or the imitation episodes
    return {"train_episodes": len(p2), "train_collisions": sum(int(r["collision"]) for r in p2),
            "train_successes": sum(int(r["success"]) for r in p2),
            "phase1_episodes": len(p1), "phase1_collisions": sum(int(r["collision"]) for r in p1),
            "phase1_converged": progress["phase1_converged"],
            "last100_success_rate": success_rate(rows, 100),
            "wall_seconds": round(progress["wall_seconds"], 2), "cpu_seconds": round(progress["cpu_seconds"], 2),
            "sim_seconds": round(progress["sim_seconds"], 2),
            "learn_seconds": round(progress["learn_seconds"], 2)}


def moving_average(x, window=20):
    x = np.asarray(x, float)
    out = np.full(len(x), np.nan)
    for i in range(len(x)):
        chunk = x[max(0, i - window + 1):i + 1]
        out[i] = np.nanmean(chunk) if np.isfinite(chunk).any() else np.nan
    return out


def plot_curves(out):
    """curves.png: the paper's Fig. 3 for MAPS (SR, collision rate, reward, ATT; moving average
    20) and the per-update diagnostics (entropies, value losses, |z|)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = read_episodes(f"{out}/episodes.csv")
    with open(f"{out}/updates.jsonl") as f:
        updates = [json.loads(line) for line in f]
    ep = np.arange(1, len(rows) + 1)
    fig, axes = plt.subplots(2, 4, figsize=(16, 7))
    panels = [("success", "success rate"), ("collision", "collision rate"), ("reward", "episode reward"),
              ("travel_time", "travel time [steps]")]
    phase2 = [i for i, r in enumerate(rows) if r["phase"] == "phase2"]
    for ax, (key, label) in zip(axes[0], panels):
        ax.plot(ep, moving_average([float(r[key]) for r in rows]))
        if phase2:
            ax.axvline(phase2[0] + 1, color="grey", ls="--", lw=0.8)
        ax.set(title=f"{label} (moving average 20)", xlabel="episode")
    diag = [("entropy", "policy entropy"), ("value_loss", "value loss"), ("approx_kl", "approx KL")]
    for ax, (key, label) in zip(axes[1], diag):
        for module in ("master", "worker"):
            pts = [(u["episode"], u[f"{module}/{key}"]) for u in updates if f"{module}/{key}" in u]
            if pts:
                ax.plot(*zip(*pts), ".", ms=2, label=module)
        ax.set(title=label, xlabel="episode", yscale="log" if key == "value_loss" else "linear")
        if ax.lines:
            ax.legend()
    pts = [(u["episode"], u["master/z_abs_mean"], u["master/z_spread"]) for u in updates if "master/z_abs_mean" in u]
    if pts:
        e, a, s = zip(*pts)
        axes[1, 3].plot(e, a, ".", ms=2, label="|z| mean")
        axes[1, 3].plot(e, s, ".", ms=2, label="z spread over states")
        axes[1, 3].legend()
    axes[1, 3].set(title="proto-plan (deterministic z)", xlabel="episode")
    fig.tight_layout()
    fig.savefig(f"{out}/curves.png", dpi=80)
    plt.close(fig)


# --- a MAPS training command ---------------------------------------------------------------------
def parse_run_args(argv, config, presets, default_preset, description, prog=None):
    """A training command's CLI over the Config dataclass `config`: one --kebab-case flag per field
    (under its GROUPS), on top of --preset (one of `presets`); plus --resume and --json. Returns
    (config, resume?, json?). Bad input or a --resume folder without a usable checkpoint is an
    InputError: one line. Whether --out may be written is the run's check (run_command, Run), not
    the parser's: parsing reads nothing but the command line and --resume's checkpoint."""
    first = Parser(add_help=False)      # the preset first, so --help shows its values
    first.add_argument("--preset", default=default_preset)
    preset = presets.get(first.parse_known_args(argv)[0].preset, {})
    parser = Parser(description=description, prog=prog)
    parser.add_argument("--preset", choices=sorted(presets), default=default_preset,
                        help="starting values: the default (the recipe, longer and on two cores), the recipe "
                             "that the studies train, the paper's configuration (paper), the prototype's recipe, "
                             "or a tiny smoke run (on the paper's values) "
                             f"(default: {default_preset})")
    parser.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    parser.add_argument("--json", action="store_true",
                        help="print the config and the summary as two JSON lines instead of the human summary")
    add_config_flags(parser, config, preset, config.GROUPS)
    given = vars(parser.parse_args(argv))
    preset_name, resume, as_json = given.pop("preset"), given.pop("resume"), given.pop("json")
    if resume:
        return resumed_config(resume, config, given=given), True, as_json
    try:
        cfg = config(**{**presets[preset_name], **given})
    except ConfigError as e:
        parser.error(str(e))
    return cfg, False, as_json


def report(cfg, summary):
    """The lines a run ends with: what was trained, how well, where it is and what to run next."""
    episodes = summary["phase1_episodes"] + summary["train_episodes"]
    phases = f" (Phase 1: {summary['phase1_episodes']})" if summary["phase1_episodes"] else ""
    last = min(500, summary["train_episodes"] or summary["phase1_episodes"])
    rate = success_rate(read_episodes(f"{cfg.out}/episodes.csv"), 500)
    return (f"trained {episodes} episodes{phases} in {summary['wall_seconds']:.0f} s\n"
            f"training success rate over the last {last} episodes: {rate:.1%}\n"
            f"run folder: {cfg.out}\n"
            f"next: python evaluate.py {shlex.quote(cfg.out)}")


def run_command(argv, parse, train, schedule_name):
    """A training command: parse, refuse an --out that holds a run before the first line (which
    names the schedule), train, report. A non-finite loss stops the run with one line; its
    checkpoint is kept."""
    cfg, resume, as_json = parse(argv)
    if not resume:
        check_out(cfg.out, cfg.force)
    print(json.dumps(dataclasses.asdict(cfg)) if as_json else
          f"{'resuming' if resume else 'training'} {cfg.out}: {schedule_name(cfg)} (every setting is in its "
          "config.json)", flush=True)
    try:
        summary = train(cfg, resume)
    except FloatingPointError as e:          # ppo_update's non-finite loss: stop, keep the checkpoint
        raise InputError(f"{e}: the run stopped; {cfg.out}/checkpoint.pt holds its last checkpoint") from None
    print(json.dumps(summary) if as_json else report(cfg, summary))
    return 0


# --- the command line ------------------------------------------------------------------------------
def parse_args(argv):
    """(config, resume?, json?) from the command line: parse_run_args over Config."""
    return parse_run_args(argv, Config, PRESETS, DEFAULT_PRESET, "Train MAPS (Algorithm 1 with the incremental "
                          "protocol).")


def schedule_name(cfg):
    """What the run's Algorithm 1 does, in words (the first line a run prints)."""
    phase = f"Phase 1 (1 learner, up to {cfg.phase1_max_episodes} episodes), then " if cfg.phase1 else ""
    cycles = ("one joint cycle" if cfg.cycles == 1 else f"{cfg.cycles} joint cycles") if cfg.schedule == "joint" \
        else f"{cfg.cycles} cycle{'s' * (cfg.cycles > 1)} of Algorithm 1 (0: joint, odd: Workers, even: Master)"
    return f"{phase}{cycles} of {cfg.episodes_per_cycle} episodes, {cfg.learners} learners"


@entry_point
def main(argv=None):
    if V is not None:     # one line where this machine rounds otherwise; training goes on
        V.check_against_highway(S.configurations())
    return run_command(argv, parse_args, train, schedule_name)


if __name__ == "__main__":
    sys.exit(main())
