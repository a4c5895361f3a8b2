"""Train MAPS: Algorithm 1 (alternating Master-Worker PPO) inside the incremental protocol (§3.7).

    python train.py                   # the recipe that learns (--preset recipe, README
                                      # "Investigation"): 10,000 episodes, seed 42, ~5 min
    python train.py --preset paper    # the paper's configuration, literally: Phase 1 (1 learner),
                                      # then Phase 2 (3 learners, 3 cycles x 300 episodes)
    python train.py --preset smoke    # a few episodes, for a quick look
    python train.py --help            # every Config field, its source and the preset's value
    python train.py --resume DIR      # continue an interrupted run (the same numbers as if it was not)

Beside the paper (MAPS §3.7, Algorithm 1 / alg:joint-training): `run_episode` is ExecuteEpisode,
`update_ppo` UpdatePPO, `which_modules_learn` lines 13-19 (cycle 0 both modules, odd cycles the
Workers, even cycles the Master), `algorithm_1` the loop, `phase1` Phase 1 of the incremental
protocol (§3.7.1: one learner until it converges; Phase 2 is Algorithm 1 with three) and `train`
the whole run. Hyperparameters: MAPS App. A (tab:hyperparameters), else Stable-Baselines3's PPO
defaults.

Config's defaults are the paper's values; a preset overrides some, flags override the preset. The
paper's recipe taken literally does not learn (README "Results"), so the CLI starts from the recipe
preset, whose changes are deviations, each ablated in the README; the investigation's switches
(issue 4) are Config fields, off by default. --imitate runs imitate.py's diagnostic instead.

The run folder (runfolder.py): config.json, episodes.csv (a row per episode), updates.jsonl (a
line per PPO update), checkpoint.pt (networks, optimizers, config, RNG states; written atomically
after Phase 1, after every cycle and at the end: Ctrl-C keeps the last), curves.png, summary.json.
stdout ends with a short summary and the `python evaluate.py` command to run next (--json: the
config and the summary as two JSON lines instead).
"""
import argparse
import dataclasses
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
from imitate import imitate
from maps import RunningNorm, proto_plan, worker_obs
from ppo import RolloutBuffer, concat_batches, ppo_update
from runfolder import (CheckpointError, RunLog, add_config_flags, atomic_write, check, copy_networks, load_checkpoint,
                       make_networks, option, plot_curves, read_episodes, save_checkpoint, seed_everything,
                       success_rate, summarize)


@dataclass
class Config:
    """Every setting of a run; the defaults are the paper's (App. A), each help names its source."""
    # environment (MAPS §3.5, §4.2)
    learners: int = option(3, "learning vehicles in Phase 2 (§4.2.3: 3 of the 5)")
    master_reward: str = option("min", "Master reward aggregation: min (Eq. 8) or mean (§3.5.2 ablation)")
    worker_reward: str = option("own", "Worker reward: own (Eq. 7) or team (the Master's, Eq. 8; ours, issue 4)")
    # networks (MAPS §3.6)
    proto_dim: int = option(4, "d, the proto-plan size (App. A: Embedding Dimension 4)")
    log_std_init: float = option(0.0, "initial log-std of the Master's Gaussian (SB3 default)")
    # PPO (App. A; SB3 defaults where it is silent)
    learning_rate: float = option(0.005, "Adam step size, Master and Workers (App. A)")
    adam_eps: float = option(1e-5, "Adam epsilon (SB3 ActorCriticPolicy default)")
    batch_size: int = option(32, "PPO minibatch size (App. A: Batch Size)")
    n_epochs: int = option(10, "PPO epochs per update (SB3 default)")
    clip_range: float = option(0.2, "PPO clip epsilon (App. A)")
    gamma: float = option(0.99, "discount (App. A)")
    gae_lambda: float = option(0.95, "GAE lambda (SB3 default)")
    ent_coef: float = option(0.0, "entropy bonus (SB3 default)")
    master_ent_coef: float = option(-1.0, "the Master's own entropy bonus; < 0: the same as --ent-coef (ours)")
    vf_coef: float = option(0.5, "value-loss weight (SB3 default)")
    max_grad_norm: float = option(0.5, "gradient clipping norm (SB3 default)")
    episodes_per_update: int = option(2, "episodes collected per PPO update (App. A: Every 2 Episodes)")
    # Algorithm 1 (App. A)
    cycles: int = option(3, "Algorithm 1 cycles (App. A: Total Cycles)")
    episodes_per_cycle: int = option(300, "episodes per cycle (App. A)")
    # incremental protocol (§3.7.1); the convergence criterion is ours
    phase1: bool = option(True, "run Phase 1 (1 learner) before Phase 2 (§3.7.1)")
    phase1_window: int = option(50, "Phase 1 converges when the success rate over this many episodes ...")
    phase1_target: float = option(0.9, "... reaches this (ours)")
    phase1_max_episodes: int = option(900, "Phase 1 budget in episodes (ours)")
    # the investigation (issue 4): deviations, each off by default (README deviations table)
    obs_norm: bool = option(False, "standardize observations by running mean/std (SB3 VecNormalize; ours)")
    reward_norm: bool = option(False, "scale rewards by the running std of the discounted return (VecNormalize; ours)")
    schedule: str = option("alternate", "alternate: Algorithm 1; joint: both modules learn in every cycle (ours)")
    master: bool = option(True, "use the Master; --no-master is the control: Workers get z = 0 and the "
                          "Master never learns (ours)")
    squash: bool = option(False, "Master samples u ~ N(mean, std) and sends z = tanh(u), SAC-style (ours)")
    # diagnostic, not the paper's method
    imitate: bool = option(False, "instead of PPO, train Master and Workers end to end by imitating a "
                           "privileged teacher (--teacher; DAgger): the architecture's ceiling (ours)")
    imitate_episodes: int = option(600, "episodes of --imitate (ours)")
    teacher: str = option("rule", "the policy --imitate copies: rule (scenarios.rule_policy) or planner "
                          "(planner.planner_policy, privileged receding-horizon search; issue 10) (ours)")
    scenarios: str = option("", "train on this scenario JSON file (e.g. splits/train.json) instead of the 72 "
                            "configurations; the test split is refused (ours, issue 10)")
    init_from: str = option("", "start from the networks of this run folder (e.g. an --imitate run), the "
                            "Master's log-std reset to --log-std-init: demonstrations followed by RL (ours)")
    # I/O
    seed: int = option(42, "random seed (App. A)")
    out: str = option("", "run folder (default runs/seed<SEED>)")
    progress: bool = option(True, "show a tqdm progress bar")

    def __post_init__(self):
        check([
            (1 <= self.learners <= E.N_MAX, f"--learners must be in 1..{E.N_MAX}"),
            (self.master_reward in ("min", "mean"), "--master-reward must be min or mean"),
            (self.worker_reward in ("own", "team"), "--worker-reward must be own or team"),
            (self.schedule in ("alternate", "joint"), "--schedule must be alternate or joint"),
            (self.proto_dim >= 1, "--proto-dim must be >= 1"),
            (self.cycles >= 1, "--cycles must be >= 1"),
            (self.episodes_per_cycle >= 1, "--episodes-per-cycle must be >= 1"),
            (self.episodes_per_update >= 1, "--episodes-per-update must be >= 1"),
            (self.phase1_max_episodes >= 1, "--phase1-max-episodes must be >= 1"),
            (self.phase1_window >= 1, "--phase1-window must be >= 1"),
            (self.imitate_episodes >= 1, "--imitate-episodes must be >= 1"),
            (self.batch_size >= 1 and self.n_epochs >= 1, "--batch-size and --n-epochs must be >= 1"),
            (self.learning_rate > 0, "--learning-rate must be > 0"),
            (0 <= self.gamma <= 1 and 0 <= self.gae_lambda <= 1, "--gamma and --gae-lambda must be in [0, 1]"),
            (self.teacher in ("rule", "planner"), "--teacher must be rule or planner"),
            (self.teacher == "rule" or self.imitate, "--teacher is the policy --imitate copies: add --imitate"),
        ])
        if self.scenarios:
            training_scenarios(self.scenarios)
        self.out = self.out or f"runs/seed{self.seed}"


TEST_SPLIT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "splits", "test.json")   # never trained on


def training_scenarios(path):
    """The configurations of a --scenarios file; ValueError (one line) if it cannot be read or if
    it is the test split: the same file, or any configuration of it (a copy, a subset, renamed)."""
    scenarios = S.load_scenarios(path)          # ScenarioError is a ValueError naming the field
    same_file = os.path.isfile(TEST_SPLIT) and os.path.samefile(path, TEST_SPLIT)
    test = {s.vehicles for s in S.load_scenarios(TEST_SPLIT)} if os.path.isfile(TEST_SPLIT) else set()
    shared = sum(s.vehicles in test for s in scenarios)
    if same_file or shared:
        raise ValueError(f"--scenarios {path}: {'is' if same_file else f'shares {shared} configurations with'} the "
                         "test split (splits/test.json), which is never trained on")
    return scenarios


# the throwaway prototype's best (issue 4): normalization, entropy bonus, large batches, no Phase 1,
# joint updates, 11x the paper's budget
PROTOTYPE = dict(obs_norm=True, reward_norm=True, learning_rate=3e-4, ent_coef=0.01, episodes_per_update=32,
                 n_epochs=5, batch_size=256, phase1=False, schedule="joint", cycles=1, episodes_per_cycle=10000)
PRESETS = {
    "paper": {},                                               # Config's defaults: the paper's recipe
    "recipe": dict(PROTOTYPE, log_std_init=-1.6),              # the CLI's default: + proto-plan std 0.2
    "prototype": PROTOTYPE,
    "smoke": dict(cycles=3, episodes_per_cycle=4, phase1_max_episodes=4, phase1_window=4, progress=False),
}
DEFAULT_PRESET = "recipe"


class RewardScale:
    """Rewards divided by the running std of their discounted return, clipped to +-10: SB3
    VecNormalize's reward normalization (ours, issue 4; the paper forgoes reward normalization,
    §3.5.1). Disabled, it passes rewards through. Its statistics are frozen while a batch is
    collected and updated after the batch's PPO update, like the observation statistics."""

    def __init__(self, gamma=0.99, enabled=False):
        self.gamma, self.enabled = gamma, enabled
        self.stats = RunningNorm(())        # of the discounted return
        self.returns, self.seen = {}, []

    def start_episode(self):
        self.returns = {}

    def __call__(self, key, reward):
        if not self.enabled:
            return reward
        self.returns[key] = self.returns.get(key, 0.0) * self.gamma + reward
        self.seen.append(self.returns[key])
        return float(np.clip(reward / np.sqrt(self.stats.var.item() + self.stats.eps), -10.0, 10.0))

    def update(self):
        if self.seen:
            self.stats.update(torch.tensor(self.seen, dtype=torch.float32))
            self.seen = []


# --- one episode (Algorithm 1, lines 7-8: ExecuteEpisode, and the trajectory into the buffers) ----
def run_episode(env, master, worker, buffers, reward_scale=None, no_master=False, team_reward=False):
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
    reward_scale: {"master": RewardScale, "workers": RewardScale}, or None for the raw rewards.
    no_master: the control of issue 4: the Workers get z = 0 (the Master still samples, unused).
    team_reward: every active Worker is paid the Master's reward (Eq. 8) instead of its own Eq. 7
        (a credit-assignment variant of issue 4).
    Returns the episode's statistics (one row of episodes.csv) and the last info.
    """
    scale = reward_scale or {"master": RewardScale(), "workers": RewardScale()}
    for s in scale.values():
        s.start_episode()
    obs, info = env.reset()                                          # Algorithm 1, line 20
    open_paths = np.zeros(env.n_learners, bool)      # learners with an unfinished path in their buffer
    while True:
        m_obs = torch.as_tensor(obs["master"])
        m_action, m_log_prob, m_value = master.act(m_obs)            # (d,) sampled, Eq. 5
        z = proto_plan(master, m_obs, not no_master, action=m_action)
        w_obs = worker_obs(obs["workers"], z)                        # (k, 4 + d), Eq. 4
        actions, w_log_probs, w_values = worker.act(w_obs)           # (k,), Eq. 6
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
            last_workers = worker.value(worker_obs(obs["workers"], proto_plan(master, m_obs, not no_master)))
        if buffers["master"] is not None:
            buffers["master"].finish_path(last_master, terminated=terminated)
        for i in np.flatnonzero(open_paths):
            buffers["workers"][i].finish_path(0.0 if terminated else last_workers[i].item(), terminated=terminated)
    return E.episode_stats(info), info


# --- the run's state -------------------------------------------------------------------------------
class Trainer:
    """What a run carries from episode to episode and saves in checkpoint.pt: the networks and
    their Adam optimizers, the reward scales, the two envs (Phase 1: one learner; Phase 2:
    cfg.learners), every RNG stream and the progress counters. Algorithm 1, lines 1-4: N is the
    env's, the buffers are made per cycle, c and S are episodes.csv."""

    def __init__(self, cfg):
        self.cfg = cfg
        seed_everything(cfg.seed)
        self.master, self.worker = make_networks(dataclasses.asdict(cfg))
        if cfg.init_from:           # ours: demonstrations (an --imitate run) followed by RL
            copy_networks(cfg.init_from, self.master, self.worker)
            with torch.no_grad():   # exploration restarts from --log-std-init (imitation never trains it)
                self.master.log_std.fill_(cfg.log_std_init)
        self.reward_scale = {"master": RewardScale(cfg.gamma, cfg.reward_norm),
                             "workers": RewardScale(cfg.gamma, cfg.reward_norm)}
        adam = lambda net: torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps)
        self.master_opt, self.worker_opt = adam(self.master), adam(self.worker)
        self.generator = torch.Generator().manual_seed(cfg.seed)     # the PPO minibatch shuffles
        configs = training_scenarios(cfg.scenarios) if cfg.scenarios else S.configurations()
        self.envs = {"phase1": E.IntersectionEnv(configs, 1, cfg.master_reward),
                     "phase2": E.IntersectionEnv(configs, cfg.learners, cfg.master_reward)}
        for n, e in enumerate(self.envs.values()):
            e.reset(seed=cfg.seed + n)    # seeds the scenario sampler (uniform over the 72 or --scenarios)
        # stage: how many of Phase 1 (if any), the cycles (or the imitation) are done
        self.progress = {"stage": 0, "episode": 0, "phase1_episodes": 0, "phase1_converged": False,
                         "updates": 0, "sim_seconds": 0.0, "learn_seconds": 0.0, "wall_seconds": 0.0}
        self.started = time.perf_counter()

    def state_dict(self):
        """checkpoint.pt's content. Python's and NumPy's global RNGs are seeded but never drawn."""
        rng = {"torch": torch.get_rng_state(), "ppo": self.generator.get_state(),
               "envs": {k: e.np_random.bit_generator.state for k, e in self.envs.items()}}
        return {"config": dataclasses.asdict(self.cfg), "master": self.master.state_dict(),
                "worker": self.worker.state_dict(), "master_opt": self.master_opt.state_dict(),
                "worker_opt": self.worker_opt.state_dict(), "progress": dict(self.progress),
                "reward_scale": {k: v.stats.state_dict() for k, v in self.reward_scale.items()}, "rng": rng}

    def load_state_dict(self, state):
        for key in ("master", "worker", "master_opt", "worker_opt"):
            getattr(self, key).load_state_dict(state[key])
        self.progress = dict(state["progress"])
        for k, v in self.reward_scale.items():
            v.stats.load_state_dict(state["reward_scale"][k])
        torch.set_rng_state(state["rng"]["torch"])
        self.generator.set_state(state["rng"]["ppo"])
        for k, e in self.envs.items():
            e.np_random.bit_generator.state = state["rng"]["envs"][k]
        self.started = time.perf_counter() - self.progress["wall_seconds"]

    def end_stage(self):
        """Phase 1, a cycle or the imitation is done: count it and write checkpoint.pt (ours, for
        --resume: a run resumes at the start of its first unfinished stage)."""
        self.progress["stage"] += 1
        self.progress["wall_seconds"] = time.perf_counter() - self.started
        save_checkpoint(self.cfg.out, self.state_dict())


# --- Algorithm 1 -----------------------------------------------------------------------------------
def update_ppo(trainer, buffers, phase, cycle, log):
    """UpdatePPO (Algorithm 1, lines 14, 16, 18) for each module whose buffer is in `buffers`:
    PPO on the Master's batch, and on the Workers' batches merged (one shared network, §3.6).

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
    if buffers["master"] is not None:
        batch = buffers["master"].get()
        master_kwargs = dict(kwargs, ent_coef=cfg.ent_coef if cfg.master_ent_coef < 0 else cfg.master_ent_coef)
        with torch.no_grad():
            z_mean = trainer.master(batch["obs"])                # (N, d) the tanh means
        stats = ppo_update(trainer.master, trainer.master_opt, batch, **master_kwargs)
        if cfg.obs_norm:
            trainer.master.obs_norm.update(batch["obs"])
        trainer.reward_scale["master"].update()
        row.update({f"master/{k}": v for k, v in stats.items()})
        row["master/z_abs_mean"] = z_mean.abs().mean().item()
        row["master/z_spread"] = z_mean.std(0).mean().item() if len(z_mean) > 1 else 0.0
        row["master/log_std"] = trainer.master.log_std.mean().item()
    if buffers["workers"] is not None:
        batch = concat_batches([b.get() for b in buffers["workers"] if len(b)])
        stats = ppo_update(trainer.worker, trainer.worker_opt, batch, **kwargs)
        if cfg.obs_norm:
            trainer.worker.obs_norm.update(batch["obs"][:, :4])
        trainer.reward_scale["workers"].update()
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
    --schedule joint (ours, issue 4)."""
    return True, True


def algorithm_1(trainer, log, phase, cycles, episodes_per_cycle, schedule=which_modules_learn, converged=None):
    """Alternating Master-Worker training (MAPS §3.7, Algorithm 1 / alg:joint-training).

    Each cycle plays `episodes_per_cycle` episodes on trainer.envs[phase] ("phase1": one learner,
    "phase2": cfg.learners), logs each, and runs UpdatePPO on the modules `schedule(cycle)` names
    every cfg.episodes_per_update episodes and after the cycle's last (App. A: "Every 2 Episodes";
    Algorithm 1 as printed updates after every episode); then it writes the checkpoint.
    cycles: the cycle numbers to run (a resumed run starts mid-way). converged(successes) -> bool:
    ends the cycle early, after an update (Phase 1's criterion). The comments are Algorithm 1's
    line numbers, counted as the algorithmic package prints them (end-if and end-for lines too);
    lines 1-4 are the Trainer's, line 20's E.Reset() opens each run_episode.
    """
    cfg, env = trainer.cfg, trainer.envs[phase]
    new_buffer = lambda: RolloutBuffer(cfg.gamma, cfg.gae_lambda)
    for cycle in cycles:                                                        # line 5
        learn_master, learn_workers = schedule(cycle)
        learn_master = learn_master and cfg.master         # --no-master (ours): the Master never learns
        buffers = {"master": new_buffer() if learn_master else None,           # line 2, for the modules
                   "workers": [new_buffer() for _ in range(env.n_learners)] if learn_workers else None}
        successes, in_buffer = [], 0
        for episode in range(1, episodes_per_cycle + 1):                        # line 6
            t0 = time.perf_counter()
            stats, _ = run_episode(env, trainer.master, trainer.worker, buffers, trainer.reward_scale,
                                   not cfg.master, cfg.worker_reward == "team")  # lines 7-8
            t1 = time.perf_counter()
            trainer.progress["sim_seconds"] += t1 - t0
            trainer.progress["episode"] += 1
            log.episode({"episode": trainer.progress["episode"], "phase": phase, "cycle": cycle,
                         **stats})                                              # lines 9-12: c and S
            successes.append(stats["success"])
            in_buffer += 1
            stop = converged is not None and converged(successes)
            if in_buffer == cfg.episodes_per_update or episode == episodes_per_cycle or stop:
                update_ppo(trainer, buffers, phase, cycle, log)                 # lines 13-19
                in_buffer = 0
            trainer.progress["learn_seconds"] += time.perf_counter() - t1
            if stop:
                break
        if converged is not None:          # how long Phase 1 ran and whether it converged (summary.json)
            trainer.progress.update(phase1_episodes=episode, phase1_converged=stop)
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
    from its first unfinished stage. Writes the run folder; returns summary.json's content."""
    torch.set_num_threads(1)   # tiny MLPs: one thread is fastest and steadiest
    trainer = Trainer(cfg)
    os.makedirs(cfg.out, exist_ok=True)
    if resume:
        trainer.load_state_dict(load_checkpoint(cfg.out))
        log = RunLog(cfg.out, trainer.progress["episode"], trainer.progress["updates"])
    else:
        atomic_write(f"{cfg.out}/config.json", lambda f: json.dump(dataclasses.asdict(cfg), f, indent=1))
        log = RunLog(cfg.out)
        save_checkpoint(cfg.out, trainer.state_dict())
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
        print(f"\ninterrupted: {cfg.out}/checkpoint.pt holds the last finished stage; "
              f"continue with --resume {cfg.out}", file=sys.stderr)
        raise SystemExit(130)
    log.bar.close()
    log.close()
    summary = summarize(cfg.out, trainer.progress)
    atomic_write(f"{cfg.out}/summary.json", lambda f: json.dump(summary, f, indent=1))
    plot_curves(cfg.out)
    return summary


# --- the command line ------------------------------------------------------------------------------
def parse_args(argv):
    """The CLI over Config: one --kebab-case flag per field, on top of --preset; plus --resume and
    --json. Returns (config, resume?, json?); a bad value is one argparse error line (exit 2)."""
    first = argparse.ArgumentParser(add_help=False)      # the preset first, so --help shows its values
    first.add_argument("--preset", default=DEFAULT_PRESET)
    preset = PRESETS.get(first.parse_known_args(argv)[0].preset, {})
    parser = argparse.ArgumentParser(description="Train MAPS (Algorithm 1 with the incremental protocol).")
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
        if given:
            parser.error(f"--resume continues a run with its own config; drop --{next(iter(given)).replace('_', '-')}")
        try:
            values = load_checkpoint(resume)["config"]
        except CheckpointError as e:
            parser.error(f"--resume: {e.reason}")
        return Config(**{**values, "out": resume}), True, as_json
    try:
        return Config(**{**PRESETS[preset_name], **given}), False, as_json
    except ValueError as e:
        parser.error(str(e))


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


def main(argv=None):
    cfg, resume, as_json = parse_args(argv)
    print(json.dumps(dataclasses.asdict(cfg)) if as_json else
          f"{'resuming' if resume else 'training'} {cfg.out} (every setting is in its config.json)", flush=True)
    summary = train(cfg, resume)
    print(json.dumps(summary) if as_json else report(cfg, summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
