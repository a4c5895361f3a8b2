"""Train MAPS: Algorithm 1 (alternating Master-Worker PPO) inside the incremental protocol (§3.7).

    python train.py                   # the recipe that learns (--preset recipe,
                                      # docs/investigation.md): 10,000 episodes, seed 42, ~5 min
    python train.py --preset paper    # the paper's configuration, literally: Phase 1 (1 learner),
                                      # then Phase 2 (3 learners, 3 cycles x 300 episodes)
    python train.py --preset smoke    # a few episodes, for a quick look
    python train.py --help            # every Config field, its source and the preset's value
    python train.py --resume DIR      # continue an interrupted run (the same numbers as if it was not)
    python train.py --out DIR --force # start DIR over (a folder that holds a run is refused)

Beside the paper (MAPS §3.7, Algorithm 1 / alg:joint-training): `run_episode` is ExecuteEpisode,
`update_ppo` UpdatePPO, `which_modules_learn` lines 13-19 (cycle 0 both modules, odd cycles the
Workers, even cycles the Master), `algorithm_1` the loop, `phase1` Phase 1 of the incremental
protocol (§3.7.1: one learner until it converges; Phase 2 is Algorithm 1 with three) and `train`
the whole run. Hyperparameters: MAPS App. A (tab:hyperparameters), else Stable-Baselines3's PPO
defaults.

Config's defaults are the paper's values; a preset overrides some, flags override the preset. The
paper's recipe taken literally does not learn (docs/results.md), so the CLI starts from the recipe
preset, whose changes are deviations, each ablated in the README; the investigation's switches
(docs/investigation.md) and the levers (docs/levers.md) are Config fields, off by default. --imitate
runs imitate.py's diagnostic instead.

Episode n of a run draws its scenario and every action sample from its own streams, seeded by
(seed, n) (episode_streams), so any process can play it: --workers N (default: one per core)
plays each batch's episodes in N processes (collect.py), and the numbers are the same for every N.

The run folder (runfolder.py): config.json, episodes.csv (a row per episode), updates.jsonl (a
line per PPO update), checkpoint.pt (networks, optimizers, statistics, PPO generator, counters;
written atomically after Phase 1, after every cycle, at the end and between two batches every
--checkpoint-seconds: Ctrl-C keeps the last), curves.png, summary.json. stdout ends with a short
summary and the `python evaluate.py` command to run next (--json: the config and the summary as
two JSON lines instead).
"""
import dataclasses
import functools
import json
import os
import shlex
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

import env as E
import scenarios as S
from cli import SEEDS, ConfigError, InputError, Parser, add_config_flags, entry_point, option, validate
from collect import ProcessPool
from imitate import imitate
from maps import RunningNorm, ThroughProtoPlan, proto_plan, worker_obs
from ppo import RolloutBuffer, concat_batches, ppo_update
from runfolder import (CheckpointError, RunLog, atomic_write, check_out, checkpoint_fits, copy_networks,
                       load_checkpoint, make_networks, plot_curves, read_episodes, resumed_config, save_checkpoint,
                       seed_everything, start_run, success_rate, summarize)


@dataclass
class Config:
    """Every setting of a run; the defaults are the paper's (App. A), each help names its source."""
    # environment (MAPS §3.5, §4.2)
    learners: int = option(3, "learning vehicles in Phase 2 (§4.2.3: 3 of the 5)", f"[1, {E.N_MAX}]")
    master_reward: str = option("min", "Master reward aggregation: min (Eq. 8) or mean (§3.5.2 ablation)",
                                choices=("min", "mean"))
    worker_reward: str = option("own", "Worker reward: own (Eq. 7) or team (the Master's, Eq. 8; ours)",
                                choices=("own", "team"))
    # networks (MAPS §3.6)
    proto_dim: int = option(4, "d, the proto-plan size (App. A: Embedding Dimension 4)", "[1, inf)")
    log_std_init: float = option(0.0, "initial log-std of the Master's Gaussian (SB3 default)",
                                 "[-20, 2]")                  # SAC's clamp of log-stds
    # PPO (App. A; SB3 defaults where it is silent)
    learning_rate: float = option(0.005, "Adam step size, Master and Workers (App. A)", "(0, 1]")
    adam_eps: float = option(1e-5, "Adam epsilon (SB3 ActorCriticPolicy default)", "(0, 1]")
    batch_size: int = option(32, "PPO minibatch size (App. A: Batch Size)", "[1, inf)")
    n_epochs: int = option(10, "PPO epochs per update (SB3 default)", "[1, inf)")
    clip_range: float = option(0.2, "PPO clip epsilon (App. A)", "(0, 1]")
    gamma: float = option(0.99, "discount (App. A)", "[0, 1]")
    gae_lambda: float = option(0.95, "GAE lambda (SB3 default)", "[0, 1]")
    ent_coef: float = option(0.0, "entropy bonus (SB3 default)", "[0, inf)")
    master_ent_coef: float = option(-1.0, "the Master's own entropy bonus; < 0: the same as --ent-coef (ours)",
                                    "(-inf, inf)")
    vf_coef: float = option(0.5, "value-loss weight (SB3 default)", "[0, inf)")
    max_grad_norm: float = option(0.5, "gradient clipping norm (SB3 default)", "(0, inf)")
    episodes_per_update: int = option(2, "episodes collected per PPO update (App. A: Every 2 Episodes)", "[1, inf)")
    # Algorithm 1 (App. A)
    cycles: int = option(3, "Algorithm 1 cycles (App. A: Total Cycles)", "[1, inf)")
    episodes_per_cycle: int = option(300, "episodes per cycle (App. A)", "[1, inf)")
    # incremental protocol (§3.7.1); the convergence criterion is ours
    phase1: bool = option(True, "run Phase 1 (1 learner) before Phase 2 (§3.7.1)")
    phase1_window: int = option(50, "Phase 1 converges when the success rate over this many episodes ...", "[1, inf)")
    phase1_target: float = option(0.9, "... reaches this (ours)", "[0, 1]")
    phase1_max_episodes: int = option(900, "Phase 1 budget in episodes (ours)", "[1, inf)")
    # the investigation (docs/investigation.md): deviations, each off by default (docs/deviations.md)
    obs_norm: bool = option(False, "standardize observations by running mean/std (SB3 VecNormalize; ours)")
    reward_norm: bool = option(False, "scale rewards by the running std of the discounted return (VecNormalize; ours)")
    schedule: str = option("alternate", "alternate: Algorithm 1; joint: both modules learn in every cycle (ours)",
                           choices=("alternate", "joint"))
    master: bool = option(True, "use the Master; --no-master is the control: Workers get z = 0 and the "
                          "Master never learns (ours)")
    squash: bool = option(False, "Master samples u ~ N(mean, std) and sends z = tanh(u), SAC-style (ours)")
    # the levers (docs/levers.md), each off by default
    differentiable_proto: bool = option(False, "the Workers' PPO loss also trains the Master's policy through z "
                                        "(DIAL, Foerster et al. 2016; CommNet, Sukhbaatar et al. 2016; ours)")
    central_value: bool = option(False, "the Workers' value network also reads s^M, with value normalization "
                                 "(MAPPO, Yu et al. 2022; ours)")
    prioritized_scenarios: bool = option(False, "draw configurations where recent episodes failed more often "
                                         "(prioritized level replay, Jiang et al. 2021; ours)")
    vary_learners: bool = option(False, f"each Phase 2 episode draws its number of learners from 1..{E.N_MAX} "
                                 "(ours, for the zero-shot test of §5.3); --learners stays the evaluation's")
    # diagnostics, not the paper's method
    route_obs: bool = option(False, "diagnostic, not the paper's: every vehicle's observed state also carries its "
                             "route as a one-hot over env.TURNS (straight, left, right), 7 features instead of Eqs. "
                             "2-4's 4, in s^M and in each Worker's own state; only the input widths change "
                             "(ours)")
    worker_sees_all: bool = option(False, "diagnostic, not the paper's: each Worker's policy (and value) also reads "
                                   "s^M, every vehicle's state, besides its own and z (ours)")
    imitate: bool = option(False, "instead of PPO, train Master and Workers end to end by imitating a "
                           "privileged teacher (--teacher; DAgger): the architecture's ceiling (ours)")
    imitate_episodes: int = option(600, "episodes of --imitate (ours)", "[1, inf)")
    teacher: str = option("rule", "the policy --imitate copies: rule (scenarios.rule_policy) or planner "
                          "(planner.planner_policy, privileged receding-horizon search) (ours)",
                          choices=("rule", "planner"))
    scenarios: str = option("", "train on this scenario JSON file (e.g. splits/train.json) instead of the 72 "
                            "configurations; the test split is refused (ours)")
    init_from: str = option("", "start from the networks of this run folder (e.g. an --imitate run), the "
                            "Master's log-std reset to --log-std-init: demonstrations followed by RL (ours)")
    # I/O
    seed: int = option(42, "random seed (App. A); episode n draws from its own streams, seeded by (seed, n)",
                       SEEDS)
    out: str = option("", "run folder (default runs/seed<SEED>)")
    force: bool = option(False, "overwrite --out if it already holds a run (its summary.json goes first)")
    progress: bool = option(True, "show a tqdm progress bar")
    workers: int = option(0, "processes that play each batch's episodes; 0: one per core this process may use. "
                          "The numbers do not depend on it (ours)", "[0, inf)")
    checkpoint_seconds: float = option(60.0, "write checkpoint.pt between two batches once this many seconds "
                                       "have passed since the last save (it is also written after every stage; "
                                       "ours)", "[0, inf)")

    def __post_init__(self):
        validate(self, [(self.teacher == "rule" or self.imitate,
                         "--teacher is the policy --imitate copies: add --imitate"),
                        (self.master or not self.differentiable_proto,
                         "--differentiable-proto trains the Master: drop --no-master")])
        if self.scenarios:
            training_scenarios(self.scenarios)
        self.out = self.out or f"runs/seed{self.seed}"
        self.workers = self.workers or available_cores()


def available_cores():
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


TEST_SPLIT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "splits", "test.json")   # never trained on


def training_scenarios(path):
    """The configurations of a --scenarios file; ConfigError (one line) if it cannot be read or if
    it is the test split: the same file, or any configuration of it (a copy, a subset, renamed)."""
    try:
        scenarios = S.load_scenarios(path)
    except (S.ScenarioError, UnicodeDecodeError) as e:
        raise ConfigError(None, f"--scenarios {path}: not a scenario file ({e})") from None
    same_file = os.path.isfile(TEST_SPLIT) and os.path.samefile(path, TEST_SPLIT)
    test = {s.vehicles for s in S.load_scenarios(TEST_SPLIT)} if os.path.isfile(TEST_SPLIT) else set()
    shared = sum(s.vehicles in test for s in scenarios)
    if same_file or shared:
        what = "is" if same_file else f"shares {shared} configurations with"
        raise ConfigError(None, f"--scenarios {path}: {what} the test split (splits/test.json), which is never "
                          "trained on")
    return scenarios


# the prototype's recipe (docs/investigation.md): normalization, entropy bonus, large batches, no Phase 1,
# joint updates, 11x the paper's budget
PROTOTYPE = dict(obs_norm=True, reward_norm=True, learning_rate=3e-4, ent_coef=0.01, episodes_per_update=32,
                 n_epochs=5, batch_size=256, phase1=False, schedule="joint", cycles=1, episodes_per_cycle=10000)
PRESETS = {
    "paper": {},                                               # Config's defaults: the paper's recipe
    "recipe": dict(PROTOTYPE, log_std_init=-1.6),              # the CLI's default: + proto-plan std 0.2
    "prototype": PROTOTYPE,
    "smoke": dict(cycles=3, episodes_per_cycle=4, phase1_max_episodes=4, phase1_window=4, progress=False,
                  workers=1),                                  # a pool would take longer to start
}
DEFAULT_PRESET = "recipe"


class RewardScale:
    """Rewards divided by the running std of their discounted return, clipped to +-10: SB3
    VecNormalize's reward normalization (ours; the paper forgoes reward normalization,
    §3.5.1). Disabled, it passes rewards through. Its statistics are frozen while a batch is
    collected and take in the batch's returns (`seen`, kept per episode) after its PPO update,
    like the observation statistics."""

    def __init__(self, gamma=0.99, enabled=False):
        self.gamma, self.enabled = gamma, enabled
        self.stats = RunningNorm(())        # of the discounted return
        self.returns, self.seen = {}, []

    def start_episode(self):
        self.returns, self.seen = {}, []

    def __call__(self, key, reward):
        if not self.enabled:
            return reward
        self.returns[key] = self.returns.get(key, 0.0) * self.gamma + reward
        self.seen.append(self.returns[key])
        return float(np.clip(reward / np.sqrt(self.stats.var.item() + self.stats.eps), -10.0, 10.0))

    def update(self, seen):
        if seen:
            self.stats.update(torch.tensor(seen, dtype=torch.float32))


# --- one episode (Algorithm 1, lines 7-8: ExecuteEpisode, and the trajectory into the buffers) ----
def episode_streams(seed, episode):
    """The random streams of episode number `episode` of a run (ours): the env's reset
    seed, which draws the scenario (uniformly from the env's), and a torch.Generator for every action
    the Master and the Workers sample, both from np.random.SeedSequence([seed, episode]). An
    episode's draws depend on nothing else, so any process can play it (--workers)."""
    env_seed, torch_seed = np.random.SeedSequence([seed, episode]).generate_state(2, np.uint64)
    return int(env_seed), torch.Generator().manual_seed(int(torch_seed))


def run_episode(env, master, worker, buffers, streams, reward_scale=None, no_master=False, team_reward=False,
                with_master_obs=False, scenario=None):
    """Play one episode with both modules stochastic; store the Master's and each learner's steps.

    Each step the Master samples a proto-plan (Eq. 5) from s^M, every learner's Worker reads
    [its x, y, vx, vy, z] (Eq. 4) and samples an action (Eq. 6). A learner's path ends at its own
    terminal step (it arrived or crashed, §3.5.3): finished with V = 0. At the episode's end the
    open paths (the Master's, and the learners still on the road) are finished the same way if
    the episode terminated, and bootstrapped if it was cut at the time limit: the Master with
    V_M(s_T), each Worker with V_W at s_T read with the Master's mean z (PPO paths that are
    truncated, not ended).

    buffers: {"master": RolloutBuffer or None, "workers": [RolloutBuffer] * k or None}; None is a
        module that is not learning now. evaluate.py has the deterministic policy.
    streams: (env seed, torch.Generator), from episode_streams: every random draw of the episode.
    reward_scale: {"master": RewardScale, "workers": RewardScale}, or None for the raw rewards.
    no_master: the no-Master control: the Workers get z = 0 (the Master still samples, unused).
    team_reward: every active Worker is paid the Master's reward (Eq. 8) instead of its own Eq. 7
        (a credit-assignment variant).
    with_master_obs: every Worker row carries s^M too (maps.worker_obs; --central-value,
        --worker-sees-all and --differentiable-proto).
    scenario: the configuration to play (--prioritized-scenarios); None: the env's reset draws it.
    Returns the episode's statistics (one row of episodes.csv) and the last info.
    """
    env_seed, generator = streams
    scale = reward_scale or {"master": RewardScale(), "workers": RewardScale()}
    for s in scale.values():
        s.start_episode()
    obs, info = env.reset(seed=env_seed, options=None if scenario is None else {"scenario": scenario})  # line 20
    open_paths = np.zeros(env.n_learners, bool)      # learners with an unfinished path in their buffer
    while True:
        m_obs = torch.as_tensor(obs["master"])
        m_action, m_log_prob, m_value = master.act(m_obs, generator=generator)   # (d,) sampled, Eq. 5
        z = proto_plan(master, m_obs, not no_master, action=m_action)
        w_obs = worker_obs(obs["workers"], z, m_obs if with_master_obs else None)   # (k, 4 + d), Eq. 4
        actions, w_log_probs, w_values = worker.act(w_obs, generator=generator)  # (k,), Eq. 6
        obs, reward, terminated, truncated, info = env.step(actions.numpy())
        if buffers["master"] is not None:
            buffers["master"].store(m_obs, m_action, scale["master"]("master", reward["master"]), m_value, m_log_prob)
        if buffers["workers"] is not None:
            for i in np.flatnonzero(info["active"]):
                r = scale["workers"](i, reward["master"] if team_reward else reward["workers"][i])
                buffers["workers"][i].store(w_obs[i], actions[i], r, w_values[i], w_log_probs[i])
                open_paths[i] = True
                if info["arrived"][i] or info["crashed"][i]:     # this learner's terminal step
                    buffers["workers"][i].finish_path(0.0, terminated=True)
                    open_paths[i] = False
        if terminated or truncated:
            break
    if buffers["master"] is not None or open_paths.any():
        m_obs = torch.as_tensor(obs["master"])
        with torch.no_grad():
            last_master = 0.0 if terminated else master.value(m_obs).item()
            z_mean = proto_plan(master, m_obs, not no_master)
            last_workers = worker.value(worker_obs(obs["workers"], z_mean, m_obs if with_master_obs else None))
        if buffers["master"] is not None:
            buffers["master"].finish_path(last_master, terminated=terminated)
        for i in np.flatnonzero(open_paths):
            buffers["workers"][i].finish_path(0.0 if terminated else last_workers[i].item(), terminated=terminated)
    return E.episode_stats(info), info


class Player:
    """What playing an episode needs: the networks, the reward scales and the two envs (Phase 1:
    one learner; Phase 2: cfg.learners). The Trainer's player plays with the run's own networks
    (--workers 1); with --workers N each worker process builds one (collect.py) and loads the
    Trainer's networks and reward statistics (`state`) before every batch."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.master, self.worker = make_networks(dataclasses.asdict(cfg))
        self.reward_scale = {"master": RewardScale(cfg.gamma, cfg.reward_norm),
                             "workers": RewardScale(cfg.gamma, cfg.reward_norm)}
        configs = training_scenarios(cfg.scenarios) if cfg.scenarios else S.configurations()
        make = lambda k: E.IntersectionEnv(configs, k, cfg.master_reward, route_obs=cfg.route_obs)
        self.envs = {"phase1": make(1), "phase2": make(cfg.learners)}
        if cfg.vary_learners:           # one env per k, for the episodes that draw it (episode_setup)
            self.envs.update({k: make(k) for k in range(1, E.N_MAX + 1)})

    def state(self):
        """The networks (the observation statistics with them) and the reward statistics."""
        return {"master": self.master.state_dict(), "worker": self.worker.state_dict(),
                "reward_scale": {k: v.stats.state_dict() for k, v in self.reward_scale.items()}}

    def load(self, state):
        self.master.load_state_dict(state["master"])
        self.worker.load_state_dict(state["worker"])
        for k, v in self.reward_scale.items():
            v.stats.load_state_dict(state["reward_scale"][k])

    def play(self, job):
        """Play episode number `episode` on envs[env] with its own streams, storing the steps of
        the modules that learn. job: (env, episode, learn the Master?, learn the Workers?,
        configuration index or None), env and configuration as episode_setup draws them.
        Returns its episodes.csv statistics, a batch per learning module (RolloutBuffer.get; the
        Workers' learner by learner) or None, the discounted returns each RewardScale saw, and
        the configuration index of the job."""
        env_key, episode, learn_master, learn_workers, scenario = job
        cfg, env = self.cfg, self.envs[env_key]
        new_buffer = lambda: RolloutBuffer(cfg.gamma, cfg.gae_lambda)
        buffers = {"master": new_buffer() if learn_master else None,                # line 2, for the modules
                   "workers": [new_buffer() for _ in range(env.n_learners)] if learn_workers else None}
        stats, _ = run_episode(env, self.master, self.worker, buffers, episode_streams(cfg.seed, episode),
                               self.reward_scale, not cfg.master, cfg.worker_reward == "team",
                               self.worker.reads_master_obs or cfg.differentiable_proto,
                               None if scenario is None else env.scenarios[scenario])
        master, workers = buffers["master"], buffers["workers"]
        arrays = lambda batch: {k: v.numpy() for k, v in batch.items()}
        return {"stats": stats, "master": None if master is None else arrays(master.get()),
                "workers": None if workers is None else arrays(concat_batches([b.get() for b in workers if len(b)])),
                "seen": {k: v.seen for k, v in self.reward_scale.items()}, "scenario": scenario}


def worker_player(cfg):
    """A worker process's Player (collect.ProcessPool's make_player)."""
    torch.set_num_threads(1)
    return Player(cfg)


def play_batch(trainer, phase, episodes, learn_master, learn_workers):
    """Algorithm 1, lines 6-8, for the episode numbers of one batch: ExecuteEpisode for each, here
    with the run's networks (--workers 1) or in the worker processes with copies of them. The
    results are the same either way and come in episode order."""
    setups = [episode_setup(trainer, phase, episode) for episode in episodes]
    jobs = [(env, episode, learn_master, learn_workers, scenario) for episode, (env, scenario) in zip(episodes, setups)]
    if trainer.pool is None:
        return [trainer.player.play(job) for job in jobs]
    return trainer.pool.map(trainer.player.state(), jobs)


def episode_setup(trainer, phase, episode):
    """What the levers draw for episode number `episode` before it is played: the env it
    plays on (`phase`'s; with --vary-learners, Phase 2's with k drawn uniformly from 1..N_MAX) and
    the configuration (None: the env's reset draws it uniformly; with --prioritized-scenarios,
    trainer.sampler's index, from the batches before). In the main process, in episode order, from
    the third word of the episode's SeedSequence (episode_streams uses the first two): the same
    draws for any --workers."""
    cfg = trainer.cfg
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, episode]).generate_state(3, np.uint64)[2])
    env = int(rng.integers(1, E.N_MAX + 1)) if cfg.vary_learners and phase == "phase2" else phase
    return env, None if trainer.sampler is None else trainer.sampler.draw(rng, episode)


def collate(episodes):
    """A batch's episodes as what UpdatePPO takes: each learning module's steps, episode after
    episode (None for a module that is not learning), and the returns each RewardScale saw."""
    batch = {}
    for module in ("master", "workers"):
        batches = [e[module] for e in episodes]
        batch[module] = None if batches[0] is None else {
            k: torch.as_tensor(np.concatenate([b[k] for b in batches])) for k in batches[0]}
    batch["seen"] = {k: [g for e in episodes for g in e["seen"][k]] for k in ("master", "workers")}
    return batch


# --- the run's state -------------------------------------------------------------------------------
class Trainer:
    """What a run carries from batch to batch and saves in checkpoint.pt: the networks and their
    Adam optimizers, the reward scales, the PPO shuffle generator and the progress counters (each
    episode's random streams are its own: episode_streams). Algorithm 1, lines 1-4: N is the
    env's, the buffers are made per episode (Player.play), c and S are episodes.csv. `pool`: the
    worker processes that play the episodes (train sets it with --workers > 1), else None."""

    def __init__(self, cfg):
        self.cfg = cfg
        seed_everything(cfg.seed)
        self.player = Player(cfg)
        self.master, self.worker = self.player.master, self.player.worker
        if cfg.init_from:           # ours: demonstrations (an --imitate run) followed by RL
            copy_networks(cfg.init_from, self.master, self.worker)
            with torch.no_grad():   # exploration restarts from --log-std-init (imitation never trains it)
                self.master.log_std.fill_(cfg.log_std_init)
        self.reward_scale, self.envs = self.player.reward_scale, self.player.envs
        self.envs["phase2"].reset(seed=cfg.seed + 1)     # the scenario draws of --imitate (imitate.py)
        adam = lambda net: torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps)
        self.master_opt, self.worker_opt = adam(self.master), adam(self.worker)
        self.generator = torch.Generator().manual_seed(cfg.seed)     # the PPO minibatch shuffles
        self.sampler = S.PrioritizedSampler(len(self.envs["phase2"].scenarios)) if cfg.prioritized_scenarios else None
        self.pool = None
        # stage: how many of Phase 1 (if any), the cycles (or the imitation) are done; stage_episodes:
        # how many episodes of the next are; successes: theirs, in Phase 1 (its criterion reads them)
        self.progress = {"stage": 0, "stage_episodes": 0, "successes": [], "episode": 0, "phase1_episodes": 0,
                         "phase1_converged": False, "updates": 0, "sim_seconds": 0.0, "learn_seconds": 0.0,
                         "wall_seconds": 0.0}
        self.started = self.saved = time.perf_counter()
        self.saved_episode = 0

    def state_dict(self):
        """checkpoint.pt's content. Python's, NumPy's and torch's global RNGs are seeded (torch's
        draws the initial weights) but never drawn in training."""
        return {"config": dataclasses.asdict(self.cfg), **self.player.state(),
                "master_opt": self.master_opt.state_dict(), "worker_opt": self.worker_opt.state_dict(),
                "progress": dict(self.progress), "rng": {"ppo": self.generator.get_state()},
                **({"sampler": self.sampler.state_dict()} if self.sampler is not None else {})}

    def load_state_dict(self, state):
        if "stage_episodes" not in state["progress"]:
            raise CheckpointError(f"{self.cfg.out}/checkpoint.pt was written before each episode had its own random "
                                  "streams: it cannot be resumed, train it again")
        self.player.load(state)
        self.master_opt.load_state_dict(state["master_opt"])
        self.worker_opt.load_state_dict(state["worker_opt"])
        self.progress = dict(state["progress"])
        self.generator.set_state(state["rng"]["ppo"])
        if self.sampler is not None:
            self.sampler.load_state_dict(state["sampler"])
        self.started = time.perf_counter() - self.progress["wall_seconds"]
        self.saved_episode = self.progress["episode"]

    def save(self):
        """Write checkpoint.pt (ours, for --resume: a run resumes after its last PPO update saved)."""
        self.progress["wall_seconds"] = time.perf_counter() - self.started
        save_checkpoint(self.cfg.out, self.state_dict())
        self.saved, self.saved_episode = time.perf_counter(), self.progress["episode"]

    def save_if_due(self):
        """Save if cfg.checkpoint_seconds have passed since the last save (between two batches)."""
        if time.perf_counter() - self.saved >= self.cfg.checkpoint_seconds:
            self.save()

    def end_stage(self):
        """Phase 1, a cycle or the imitation is done: count it and save."""
        self.progress.update(stage=self.progress["stage"] + 1, stage_episodes=0, successes=[])
        self.save()


# --- Algorithm 1 -----------------------------------------------------------------------------------
def update_ppo(trainer, batch, phase, cycle, log):
    """UpdatePPO (Algorithm 1, lines 14, 16, 18) for each module that has a batch in `batch`
    (collate's): PPO on the Master's, and on the Workers' steps merged (one shared network, §3.6).

    Then the running observation and reward statistics (--obs-norm, --reward-norm; ours) take in
    the batch, so a batch is acted on and learned from with the same statistics. Logs one line of
    updates.jsonl: each module's PPO diagnostics, and the Master's deterministic z on the batch.
    """
    cfg = trainer.cfg
    kwargs = dict(n_epochs=cfg.n_epochs, batch_size=cfg.batch_size, clip_range=cfg.clip_range,
                  vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef, max_grad_norm=cfg.max_grad_norm,
                  generator=trainer.generator)
    progress = trainer.progress
    progress["updates"] += 1
    row = {"update": progress["updates"], "episode": progress["episode"], "phase": phase, "cycle": cycle}
    if batch["master"] is not None:
        master_kwargs = dict(kwargs, ent_coef=cfg.ent_coef if cfg.master_ent_coef < 0 else cfg.master_ent_coef)
        with torch.no_grad():
            z_mean = trainer.master(batch["master"]["obs"])      # (N, d) the tanh means
        stats = ppo_update(trainer.master, trainer.master_opt, batch["master"], **master_kwargs)
        if cfg.obs_norm:
            trainer.master.obs_norm.update(batch["master"]["obs"])
        trainer.reward_scale["master"].update(batch["seen"]["master"])
        row.update({f"master/{k}": v for k, v in stats.items()})
        row["master/z_abs_mean"] = z_mean.abs().mean().item()
        row["master/z_spread"] = z_mean.std(0).mean().item() if len(z_mean) > 1 else 0.0
        row["master/log_std"] = trainer.master.log_std.mean().item()
    if batch["workers"] is not None:
        model, optimizers = trainer.worker, trainer.worker_opt
        if cfg.differentiable_proto:     # lever a: the Workers' loss trains the Master through z
            model, optimizers = ThroughProtoPlan(trainer.master, trainer.worker), [trainer.worker_opt, trainer.master_opt]
        stats = ppo_update(model, optimizers, batch["workers"], value_norm=trainer.worker.value_norm, **kwargs)
        if cfg.obs_norm:
            trainer.worker.obs_norm.update(batch["workers"]["obs"][:, :trainer.worker.features])
        trainer.reward_scale["workers"].update(batch["seen"]["workers"])
        row.update({f"worker/{k}": v for k, v in stats.items()})
    log.update(row)


def which_modules_learn(cycle):
    """(update the Master?, update the Workers?) in `cycle`: Algorithm 1, lines 13-19."""
    if cycle == 0:
        return True, True       # Joint
    elif cycle % 2 == 0:
        return True, False      # Master only
    else:
        return False, True      # Workers only


def joint(cycle):
    """Both modules learn in every cycle, like Algorithm 1's cycle 0: Phase 1 (§3.7.1), and
    --schedule joint (ours)."""
    return True, True


def algorithm_1(trainer, log, phase, cycles, episodes_per_cycle, schedule=which_modules_learn, converged=None):
    """Alternating Master-Worker training (MAPS §3.7, Algorithm 1 / alg:joint-training).

    Each cycle plays `episodes_per_cycle` episodes on the "phase1" env (one learner) or the
    "phase2" one (cfg.learners), a batch of cfg.episodes_per_update at a time (App. A: "Every 2
    Episodes"; Algorithm 1 as printed updates after every episode; a cycle's last batch may be
    smaller), logs each episode and runs UpdatePPO on the modules `schedule(cycle)` names after
    every batch; then it writes the checkpoint (and between two batches, once
    cfg.checkpoint_seconds have passed since the last). cycles: the cycle numbers to run (a
    resumed run starts mid-way, mid-cycle too, at progress["stage_episodes"]).
    converged(successes) -> bool: Phase 1's criterion, on the stage's successes so far. It is
    checked after each episode in episode order once the batch is back; the episodes after the
    first one that satisfies it are dropped, unlogged and unlearned from, and the stage ends
    after the update on the rest, as if it had been checked while playing (so the result does
    not depend on --workers). The comments are Algorithm 1's line numbers, counted as the
    algorithmic package prints them (end-if and end-for lines too); lines 1-4 are the Trainer's,
    line 20's E.Reset() opens each run_episode.
    """
    cfg, progress = trainer.cfg, trainer.progress
    for cycle in cycles:                                                        # line 5
        learn_master, learn_workers = schedule(cycle)
        learn_master = learn_master and cfg.master         # --no-master (ours): the Master never learns
        stop = False
        while progress["stage_episodes"] < episodes_per_cycle and not stop:     # line 6, a batch at a time
            trainer.save_if_due()                       # between two batches (ours, for --resume)
            first = progress["episode"] + 1
            size = min(cfg.episodes_per_update, episodes_per_cycle - progress["stage_episodes"])
            t0 = time.perf_counter()
            episodes = play_batch(trainer, phase, range(first, first + size), learn_master, learn_workers)  # 7-8
            t1 = time.perf_counter()
            for n, episode in enumerate(episodes):
                progress["episode"] += 1
                progress["stage_episodes"] += 1
                log.episode({"episode": progress["episode"], "phase": phase, "cycle": cycle,
                             **episode["stats"]})                               # lines 9-12: c and S
                if trainer.sampler is not None:  # --prioritized-scenarios: the outcome updates its score
                    trainer.sampler.record(episode["scenario"], episode["stats"]["success"], progress["episode"])
                if converged is not None:
                    progress["successes"].append(episode["stats"]["success"])
                    stop = converged(progress["successes"])
                    if stop:
                        episodes = episodes[:n + 1]
                        break
            update_ppo(trainer, collate(episodes), phase, cycle, log)          # lines 13-19
            progress["sim_seconds"] += t1 - t0
            progress["learn_seconds"] += time.perf_counter() - t1
        if converged is not None:          # how long Phase 1 ran and whether it converged (summary.json)
            progress.update(phase1_episodes=progress["stage_episodes"], phase1_converged=stop)
        trainer.end_stage()


def phase1(trainer, log):
    """Phase 1 of the incremental protocol (MAPS §3.7.1): "Train with 1 learning agent until
    convergence", before Phase 2 adds two more (Algorithm 1 with cfg.learners).

    One cycle of joint updates with one learner (logged as cycle -1), stopped as soon as the
    success rate over the last cfg.phase1_window episodes reaches cfg.phase1_target, or after
    cfg.phase1_max_episodes. The paper gives neither criterion nor budget: both are ours.
    """
    cfg = trainer.cfg

    def converged(successes):
        window = successes[-cfg.phase1_window:]
        return len(successes) >= cfg.phase1_window and bool(np.mean(window) >= cfg.phase1_target)
    algorithm_1(trainer, log, "phase1", [-1], cfg.phase1_max_episodes, joint, converged)


# --- the whole run ---------------------------------------------------------------------------------
def train(cfg, resume=False):
    """Run the protocol: Phase 1 (if cfg.phase1), then Algorithm 1 with cfg.learners learners,
    or the imitation diagnostic instead (--imitate). resume=True continues cfg.out's checkpoint
    from its last save. With cfg.workers > 1 the episodes are played by that many worker processes
    (collect.py), started before anything else. Writes the run folder; returns summary.json's
    content. A folder that already holds a run is refused (InputError) unless cfg.force; while a
    run writes, its folder has no summary.json (runfolder.start_run)."""
    torch.set_num_threads(1)   # tiny MLPs: one thread is fastest and steadiest
    if not resume:
        check_out(cfg.out, cfg.force)
    trainer = Trainer(cfg)
    if resume:
        state = load_checkpoint(cfg.out)
        with checkpoint_fits(cfg.out, "cannot be resumed"):
            trainer.load_state_dict(state)
        log = RunLog(cfg.out, trainer.progress["episode"], trainer.progress["updates"])   # refuses cut logs
        start_run(cfg.out, resume=True)
    else:
        start_run(cfg.out)
        atomic_write(f"{cfg.out}/config.json", lambda f: json.dump(dataclasses.asdict(cfg), f, indent=1))
        log = RunLog(cfg.out)
        trainer.save()
    if cfg.workers > 1 and not cfg.imitate:      # forked before tqdm starts its thread
        trainer.pool = ProcessPool(cfg.workers, functools.partial(worker_player, cfg))
    done = trainer.progress["stage"]          # stages finished: Phase 1, then one per cycle
    phase1_episodes = trainer.progress["phase1_episodes"] if done else cfg.phase1_max_episodes   # may stop early
    total = cfg.imitate_episodes if cfg.imitate else cfg.phase1 * phase1_episodes + cfg.cycles * cfg.episodes_per_cycle
    log.bar = tqdm(total=total, initial=trainer.progress["episode"], disable=not cfg.progress, dynamic_ncols=True)
    try:
        if cfg.imitate:                       # the diagnostic instead of the method: one stage
            if done == 0:
                imitate(trainer, log)
                trainer.end_stage()
        else:
            if cfg.phase1 and done == 0:
                phase1(trainer, log)
                log.bar.total -= cfg.phase1_max_episodes - trainer.progress["phase1_episodes"]
            schedule = which_modules_learn if cfg.schedule == "alternate" else joint
            cycles = range(trainer.progress["stage"] - int(cfg.phase1), cfg.cycles)
            algorithm_1(trainer, log, "phase2", cycles, cfg.episodes_per_cycle, schedule)
    except KeyboardInterrupt:
        log.bar.close()
        log.close()
        print(f"\ninterrupted: {cfg.out}/checkpoint.pt holds the first {trainer.saved_episode} episodes; "
              f"continue with --resume {cfg.out}", file=sys.stderr)
        raise SystemExit(130)
    finally:
        if trainer.pool is not None:
            trainer.pool.close()
    log.bar.close()
    log.close()
    summary = summarize(cfg.out, trainer.progress)
    atomic_write(f"{cfg.out}/summary.json", lambda f: json.dump(summary, f, indent=1))
    plot_curves(cfg.out)
    return summary


# --- the command line ------------------------------------------------------------------------------
def parse_args(argv):
    """The CLI over Config: one --kebab-case flag per field, on top of --preset; plus --resume and
    --json. Returns (config, resume?, json?). Bad input or a --resume folder without a usable
    checkpoint is an InputError: one line. Whether --out may be written is the run's check
    (main, train), not the parser's: parsing reads nothing but the command line and --resume's
    checkpoint."""
    first = Parser(add_help=False)      # the preset first, so --help shows its values
    first.add_argument("--preset", default=DEFAULT_PRESET)
    preset = PRESETS.get(first.parse_known_args(argv)[0].preset, {})
    parser = Parser(description="Train MAPS (Algorithm 1 with the incremental protocol).")
    parser.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET,
                        help="starting values: the recipe that learns, the paper's configuration (paper), "
                             f"the prototype's recipe, or a tiny smoke run (on the paper's values) "
                             f"(default: {DEFAULT_PRESET})")
    parser.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    parser.add_argument("--json", action="store_true",
                        help="print the config and the summary as two JSON lines instead of the human summary")
    add_config_flags(parser, Config, preset)
    given = vars(parser.parse_args(argv))
    preset_name, resume, as_json = given.pop("preset"), given.pop("resume"), given.pop("json")
    if resume:
        return resumed_config(resume, Config, given=given), True, as_json
    try:
        cfg = Config(**{**PRESETS[preset_name], **given})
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


@entry_point
def main(argv=None):
    cfg, resume, as_json = parse_args(argv)
    if not resume:                # before the first line: an --out that holds a run is refused
        check_out(cfg.out, cfg.force)
    print(json.dumps(dataclasses.asdict(cfg)) if as_json else
          f"{'resuming' if resume else 'training'} {cfg.out} (every setting is in its config.json)", flush=True)
    try:
        summary = train(cfg, resume)
    except FloatingPointError as e:          # ppo_update's non-finite loss: stop, keep the checkpoint
        raise InputError(f"{e}: the run stopped; {cfg.out}/checkpoint.pt holds its last checkpoint") from None
    print(json.dumps(summary) if as_json else report(cfg, summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
