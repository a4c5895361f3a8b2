"""Train MAPS: Algorithm 1 (alternating Master-Worker PPO) inside the incremental protocol (§3.7).

    python train.py                   # the recipe that learns: 10,000 episodes, seed 42
    python train.py --preset paper    # the paper's configuration (App. A): Phase 1 (1 learner),
                                      # then Phase 2 (3 learners, 3 cycles x 300 episodes)
    python train.py --resume DIR      # continue an interrupted run (the same numbers as if it was not)

Beside the paper (§3.7, Algorithm 1): `run_episodes` is ExecuteEpisode, `Trainer.update`
UpdatePPO, `which_modules_learn` lines 13-19, `algorithm_1` the loop, `phase1` Phase 1 of the
incremental protocol and `train` the whole run. Config's defaults are the paper's values; the
recipe (the default preset) departs from them where the paper taken literally does not learn:
running-statistics normalization of observations and rewards (SB3's VecNormalize), 256-episode
batches, one joint cycle of 10,000 episodes, no Phase 1 and the proto-plan's std at 0.2
(docs/deviations.md says why, row by row). The plumbing (run folder, checkpoint, --resume, the
command line) is runfolder.Run's; research/train.py adds the research switches by subclassing
Trainer.
"""
import dataclasses
import sys

import numpy as np
import torch
from gymnasium.utils import seeding

import env as E
import scenarios as S
import vector_env as V
from cli import SEEDS, entry_point, option, validate
from maps import RunningNorm, proto_plan
from ppo import RolloutBuffer, concat_batches, ppo_update
from runfolder import Run, make_networks, parse_run_args, run_command, seed_everything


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
        validate(self)
        self.out = self.out or f"runs/seed{self.seed}"


# the prototype's recipe (docs/investigation.md): normalization, entropy bonus, large batches, no
# Phase 1, joint updates, 11x the paper's budget
PROTOTYPE = dict(obs_norm=True, reward_norm=True, learning_rate=3e-4, ent_coef=0.01, episodes_per_update=32,
                 n_epochs=5, batch_size=256, phase1=False, schedule="joint", cycles=1, episodes_per_cycle=10000)
# batches 8x the prototype's, played at once on the vector env, with the PPO step scaled to them
# (a batch-size sweep at 10,000 episodes: the scaling study's, research/)
SCALED = dict(episodes_per_update=256, lockstep=256, batch_size=2048, n_epochs=10, learning_rate=1e-3)
PRESETS = {
    "paper": {},                                               # Config's defaults: the paper's recipe
    "recipe": dict(PROTOTYPE, log_std_init=-1.6, **SCALED),    # the CLI's default: + proto-plan std 0.2, scaled batches
    "prototype": PROTOTYPE,
    "smoke": dict(cycles=3, episodes_per_cycle=4, phase1_max_episodes=4, phase1_window=4, progress=False),
}
DEFAULT_PRESET = "recipe"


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
        its trajectory in fresh buffers (line 2) for the modules that learn; cfg.lockstep at a
        time, on the vector env. Returns, per episode, its
        statistics, a batch per learning module (None for the other) and the returns it saw."""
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
        """`width` of env's episodes at once: its configurations, k and rewards, each played once."""
        return V.VectorIntersectionEnv(env.scenarios, env.n_learners, width, env.master_reward, env.route_obs,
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
                episodes = trainer.play(phase, range(first, first + size), learn_master, learn_workers)  # lines 7-8
            for n, episode in enumerate(episodes):
                run.log_episode(phase, cycle, episode["stats"])               # lines 9-12: c and S
                if converged is not None:
                    progress["successes"].append(episode["stats"]["success"])
                    stop = converged(progress["successes"])
                    if stop:
                        episodes = episodes[:n + 1]
                        break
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
    with trainer.run.going(cfg.phase1 * phase1_episodes + cfg.cycles * cfg.episodes_per_cycle):
        if cfg.phase1 and progress["stage"] == 0:
            phase1(trainer)
        schedule = which_modules_learn if cfg.schedule == "alternate" else joint
        algorithm_1(trainer, "phase2", range(progress["stage"] - int(cfg.phase1), cfg.cycles), cfg.episodes_per_cycle,
                    schedule)
    return trainer.run.summary



# --- the command line ------------------------------------------------------------------------------
def parse_args(argv):
    """(config, resume?, json?) from the command line: runfolder.parse_run_args over Config."""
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
    V.check_against_highway(S.configurations())    # one line where this machine rounds otherwise; training goes on
    return run_command(argv, parse_args, train, schedule_name)


if __name__ == "__main__":
    sys.exit(main())
