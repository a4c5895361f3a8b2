"""Train MAPS: Algorithm 1 (alternating Master-Worker PPO) inside the incremental protocol (§3.7).

    python train.py                   # the recipe that learns: 10,000 episodes, seed 42
    python train.py --preset paper    # the paper's configuration, literally: Phase 1 (1 learner),
                                      # then Phase 2 (3 learners, 3 cycles x 300 episodes)
    python train.py --preset smoke    # a few episodes, for a quick look
    python train.py --resume DIR      # continue an interrupted run (the same numbers as if it was not)

Where the recipe (the default) departs from the paper, and why (docs/investigation.md,
docs/scaling.md): the paper's configuration taken literally does not learn (docs/results.md), so
the recipe standardizes observations and rewards by running statistics (--obs-norm, --reward-norm;
SB3's VecNormalize), updates on large batches (256 episodes played at once on the vector env,
minibatch 2048, 10 epochs, learning rate 1e-3, entropy 0.01), skips Phase 1, updates both modules
in one joint cycle instead of alternating them, trains 10,000 episodes instead of 900 and starts
the proto-plan's std at 0.2. `--preset paper` is
Config's defaults, the paper's values (App. A), and runs Algorithm 1's alternation.

Beside the paper (MAPS §3.7, Algorithm 1 / alg:joint-training): `run_episode` is ExecuteEpisode,
`update_ppo` UpdatePPO, `which_modules_learn` lines 13-19 (cycle 0 both modules, odd cycles the
Workers, even cycles the Master), `algorithm_1` the loop, `phase1` Phase 1 of the incremental
protocol (§3.7.1: one learner until it converges; Phase 2 is Algorithm 1 with three) and `train`
the whole run. The plumbing (the run folder, checkpoints, --resume, the progress bar) is
runfolder.Run's; the research switches are research/train.py's.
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
from maps import RunningNorm, proto_plan, worker_obs
from ppo import RolloutBuffer, concat_batches, ppo_update
from runfolder import Run, make_networks, parse_run_args, run_command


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

    def checks(self):
        """(ok, message) pairs that relate fields (cli.validate)."""
        return []

    def __post_init__(self):
        validate(self, self.checks())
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
    Disabled, it passes rewards through. Its statistics are frozen while a batch is collected and
    take in the batch's discounted returns (run_episode keeps them per episode) after its PPO
    update, like the observation statistics."""

    def __init__(self, gamma=0.99, enabled=False):
        self.gamma, self.enabled = gamma, enabled
        self.stats = RunningNorm(())        # of the discounted return

    def __call__(self, reward):
        """The rewards (any shape) as the learner sees them."""
        if not self.enabled:
            return reward
        return np.clip(reward / np.sqrt(self.stats.var.item() + self.stats.eps), -10.0, 10.0)

    def update(self, seen):
        if seen:
            self.stats.update(torch.tensor(seen, dtype=torch.float32))


# --- one episode (Algorithm 1, lines 7-8: ExecuteEpisode, and the trajectory into the buffers) ----
def episode_streams(seed, episode):
    """The random streams of episode number `episode` of a run (ours): the env's reset seed, which
    draws the scenario (uniformly from the env's), and a torch.Generator for every action the
    Master and the Workers sample, both from np.random.SeedSequence([seed, episode]). An episode's
    draws depend on nothing else, so it plays the same alone or beside others (--lockstep)."""
    env_seed, torch_seed = np.random.SeedSequence([seed, episode]).generate_state(2, np.uint64)
    return int(env_seed), torch.Generator().manual_seed(int(torch_seed))


def run_episode(venv, master, worker, buffers, streams, reward_scale=None, use_master=True, scenarios=None):
    """Play venv.num_envs episodes at once, in lockstep on the vector env (vector_env.py), both
    modules stochastic; store each episode's Master steps and each of its learners' steps.

    Each step the Master samples a proto-plan (Eq. 5) from s^M, every learner's Worker reads
    [its x, y, vx, vy, z] (Eq. 4) and samples an action (Eq. 6), for the episodes still running,
    their forward passes batched. A learner's path ends at its own terminal step (it arrived or
    crashed, §3.5.3): finished with V = 0. At an episode's end its open paths (the Master's, and
    the learners still on the road) are finished the same way if it terminated, and bootstrapped
    if it was cut at the time limit: the Master with V_M(s_T), each Worker with V_W at s_T read
    with the Master's mean z (PPO paths that are truncated, not ended).

    buffers: per episode, {"master": RolloutBuffer or None, "workers": [RolloutBuffer] * k or
        None}; None is a module that is not learning now. evaluate.py has the deterministic policy.
    streams: per episode, (env seed, torch.Generator) from episode_streams: its every random draw.
        Each episode samples from its own generator, so its draws do not depend on which episodes
        share its lockstep; with one episode at a time the numbers are highway-env's own (the
        vector env is bit-identical to env.IntersectionEnv), with more the batched forward passes
        round differently (within a few ulps).
    reward_scale: {"master": RewardScale, "workers": RewardScale}, or None for the raw rewards.
    use_master=False: the no-Master control, the Workers get z = 0 (the Master still samples, unused).
    scenarios: per episode, its configuration, or None to draw it from venv.scenarios with its
        env seed (as env.IntersectionEnv.reset(seed=...) draws it).
    Returns each episode's statistics (a row of episodes.csv) and the discounted returns each
    RewardScale saw in it (step by step, the learners of a step in order; none if it is disabled).
    """
    rows, k = range(venv.num_envs), venv.n_learners
    scale = reward_scale or {"master": RewardScale(), "workers": RewardScale()}
    generators = [generator for _, generator in streams]
    drawn = [venv.scenarios[int(seeding.np_random(env_seed)[0].integers(len(venv.scenarios)))]
             for env_seed, _ in streams]
    scenarios = [s if s is not None else d for s, d in zip(scenarios or [None] * len(drawn), drawn)]
    master_rows = worker.reads_master_obs               # s^M in every Worker row too (maps.worker_obs)
    obs, info = venv.reset(options={"scenarios": scenarios})                             # line 20
    steps = []          # per step, the rows still running and what they did (the trajectories)
    ended = np.zeros(venv.num_envs, bool)            # terminated (not cut at the time limit)
    while venv.running.any():
        playing = np.flatnonzero(venv.running)                                   # the R rows still running
        row_generators = [generators[b] for b in playing]
        m_obs = torch.as_tensor(obs["master"][playing])                          # (R, 4 * N_max)
        m_action, m_log_prob, m_value = master.act(m_obs, generator=row_generators)  # Eq. 5
        z = proto_plan(master, m_obs, use_master, action=m_action)               # (R, d)
        w_obs = worker_obs(obs["workers"][playing], z[:, None], m_obs[:, None] if master_rows else None)  # Eq. 4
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
        last_workers = worker.value(worker_obs(obs["workers"], z_mean[:, None], m_obs[:, None] if master_rows else None))
    paths = episode_paths(steps, venv.num_envs)
    seen = []
    for b, path in enumerate(paths):
        m_returns, w_returns = discounted_returns(path["m_reward"], scale["master"].gamma), \
            discounted_returns(path["w_reward"], scale["workers"].gamma, path["active"])
        seen.append({"master": m_returns.tolist() if scale["master"].enabled else [],
                     "workers": w_returns[path["active"]].tolist() if scale["workers"].enabled else []})
        if buffers[b]["master"] is not None:
            buffers[b]["master"].extend(path["m_obs"], path["m_action"], scale["master"](path["m_reward"]),
                                        path["m_value"], path["m_log_prob"])
            buffers[b]["master"].finish_path(0.0 if ended[b] else last_master[b].item(), terminated=bool(ended[b]))
        if buffers[b]["workers"] is None:
            continue
        w_rewards = scale["workers"](path["w_reward"])
        for i in range(k):
            on = path["active"][:, i]                    # the steps learner i drove
            if not on.any():
                continue
            buffers[b]["workers"][i].extend(path["w_obs"][on, i], path["actions"][on, i], w_rewards[on, i],
                                            path["w_value"][on, i], path["w_log_prob"][on, i])
            if path["last"][on, i][-1]:                  # its terminal step: arrived or crashed
                buffers[b]["workers"][i].finish_path(0.0, terminated=True)
            else:                                        # still on the road at the episode's end
                buffers[b]["workers"][i].finish_path(0.0 if ended[b] else last_workers[b, i].item(),
                                                     terminated=bool(ended[b]))
    stats = [E.episode_stats({key: value[b] for key, value in info.items()}) for b in rows]
    return stats, seen


def episode_paths(steps, width):
    """run_episode's steps as each episode's own: per episode, each quantity over the T_b steps it
    played, (T_b, ...). An episode plays from the first step until it ends, so its steps are the
    first T_b."""
    played = np.zeros(width, int)
    full = {key: np.zeros((len(steps), width, *np.shape(value)[1:]), np.asarray(value).dtype)
            for key, value in steps[0].items() if key != "playing"}     # (T, width, ...), zero where not playing
    for t, step in enumerate(steps):
        played[step["playing"]] += 1
        for key, array in full.items():
            array[t, step["playing"]] = step[key]
    return [{key: array[:played[b], b] for key, array in full.items()} for b in range(width)]


def discounted_returns(rewards, gamma, active=None):
    """The discounted return after each step of one path, G_t = gamma * G_{t-1} + r_t from G = 0,
    what RewardScale's statistics take in. rewards: (T,) or (T, k); active: (T, k), the steps each
    learner drove (its return stands still on the others)."""
    returns, g = np.zeros_like(rewards, dtype=np.float64), np.zeros(np.shape(rewards)[1:])
    for t in range(len(rewards)):
        g = g * gamma + rewards[t] if active is None else np.where(active[t], g * gamma + rewards[t], g)
        returns[t] = g
    return returns


class Player:
    """What playing an episode needs: the networks, the reward scales and the two envs (Phase 1:
    one learner; Phase 2: cfg.learners); they are the run's own, saved and loaded with its
    checkpoint (`state`, `load`). A job is (env, episode number, learn the Master?, learn the
    Workers?, reset options)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.master, self.worker = self.make_networks()
        self.reward_scale = {"master": RewardScale(cfg.gamma, cfg.reward_norm),
                             "workers": RewardScale(cfg.gamma, cfg.reward_norm)}
        self.envs = {"phase1": self.make_env(1), "phase2": self.make_env(cfg.learners)}

    def make_networks(self):
        return make_networks(dataclasses.asdict(self.cfg))

    def make_env(self, learners):
        return E.IntersectionEnv(S.configurations(), learners, self.cfg.master_reward)

    def state(self):
        """The networks (the observation statistics with them) and the reward statistics."""
        return {"master": self.master.state_dict(), "worker": self.worker.state_dict(),
                "reward_scale": {k: v.stats.state_dict() for k, v in self.reward_scale.items()}}

    def load(self, state):
        self.master.load_state_dict(state["master"])
        self.worker.load_state_dict(state["worker"])
        for k, v in self.reward_scale.items():
            v.stats.load_state_dict(state["reward_scale"][k])

    def job(self, phase, episode, learn_master, learn_workers):
        """Episode number `episode` of `phase` as a job for play (called in episode order)."""
        return phase, episode, learn_master, learn_workers, None

    def play_batch(self, jobs):
        """The jobs' results in order: cfg.lockstep episodes at a time in lockstep on the vector
        env (the episodes of one env together), each with its own streams, storing the steps of
        the modules that learn. A result: its episodes.csv statistics, a batch per learning module
        (RolloutBuffer.get; the Workers' learner by learner) or None, the discounted returns each
        RewardScale saw, and the reset options of the job."""
        results = [None] * len(jobs)
        for start in range(0, len(jobs), self.cfg.lockstep):
            group = range(start, min(start + self.cfg.lockstep, len(jobs)))
            for env_key in dict.fromkeys(jobs[n][0] for n in group):
                members = [n for n in group if jobs[n][0] == env_key]
                for n, result in zip(members, self.play_lockstep([jobs[n] for n in members])):
                    results[n] = result
        return results

    def play_lockstep(self, jobs):
        """play_batch for jobs of one env, all at once (train.run_episode)."""
        cfg, env = self.cfg, self.envs[jobs[0][0]]
        new_buffer = lambda: RolloutBuffer(cfg.gamma, cfg.gae_lambda)
        buffers = [{"master": new_buffer() if learn_master else None,                # line 2, for the modules
                    "workers": [new_buffer() for _ in range(env.n_learners)] if learn_workers else None}
                   for _, _, learn_master, learn_workers, _ in jobs]
        stats, seen = run_episode(self.make_vector_env(env, len(jobs)), self.master, self.worker, buffers,
                                  [episode_streams(cfg.seed, episode) for _, episode, *_ in jobs], self.reward_scale,
                                  cfg.master, [options and options["scenario"] for *_, options in jobs])
        arrays = lambda batch: {k: v.numpy() for k, v in batch.items()}
        return [{"stats": episode_stats, "master": None if b["master"] is None else arrays(b["master"].get()),
                 "workers": None if b["workers"] is None else
                 arrays(concat_batches([w.get() for w in b["workers"] if len(w)])),
                 "seen": episode_seen, "options": job[4]}
                for job, b, episode_stats, episode_seen in zip(jobs, buffers, stats, seen)]

    def make_vector_env(self, env, width):
        """The vector env that plays `width` of env's episodes at once: its configurations, k and
        rewards, each episode once (no autoreset)."""
        return V.VectorIntersectionEnv(env.scenarios, env.n_learners, width, env.master_reward, env.route_obs,
                                       autoreset_mode=V.AutoresetMode.DISABLED)

    def learner(self, module, run):
        """(model, optimizer, extra ppo_update arguments) that UpdatePPO trains for `module`."""
        return (self.master, run.master_opt, {}) if module == "master" else (self.worker, run.worker_opt, {})

    def record(self, episode, number):
        """Take in a logged episode's result (in episode order; for a player that draws from them)."""

    def extra_state(self):
        """What else checkpoint.pt keeps of the player (beside `state`)."""
        return {}

    def load_extra_state(self, state):
        """Load what extra_state saved."""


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


# --- Algorithm 1 -----------------------------------------------------------------------------------
def update_ppo(run, batch, phase, cycle):
    """UpdatePPO (Algorithm 1, lines 14, 16, 18) for each module that has a batch in `batch`
    (collate's): PPO on the Master's, and on the Workers' steps merged (one shared network, §3.6).

    Then the running observation and reward statistics (--obs-norm, --reward-norm; ours) take in
    the batch, so a batch is acted on and learned from with the same statistics. Logs one line of
    updates.jsonl: each module's PPO diagnostics, and the Master's deterministic z on the batch.
    """
    cfg, player = run.cfg, run.player
    kwargs = dict(n_epochs=cfg.n_epochs, batch_size=cfg.batch_size, clip_range=cfg.clip_range,
                  vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef, max_grad_norm=cfg.max_grad_norm,
                  generator=run.generator)
    run.progress["updates"] += 1
    row = {"update": run.progress["updates"], "episode": run.progress["episode"], "phase": phase, "cycle": cycle}
    if batch["master"] is not None:
        master, optimizer, extra = player.learner("master", run)
        with torch.no_grad():
            z_mean = master(batch["master"]["obs"])      # (N, d) the tanh means
        stats = ppo_update(master, optimizer, batch["master"], **{**kwargs, **extra})
        if cfg.obs_norm:
            master.obs_norm.update(batch["master"]["obs"])
        player.reward_scale["master"].update(batch["seen"]["master"])
        row.update({f"master/{k}": v for k, v in stats.items()})
        row["master/z_abs_mean"] = z_mean.abs().mean().item()
        row["master/z_spread"] = z_mean.std(0).mean().item() if len(z_mean) > 1 else 0.0
        row["master/log_std"] = master.log_std.mean().item()
    if batch["workers"] is not None:
        model, optimizer, extra = player.learner("workers", run)
        stats = ppo_update(model, optimizer, batch["workers"], **{**kwargs, **extra})
        if cfg.obs_norm:
            player.worker.obs_norm.update(batch["workers"]["obs"][:, :player.worker.features])
        player.reward_scale["workers"].update(batch["seen"]["workers"])
        row.update({f"worker/{k}": v for k, v in stats.items()})
    run.log.update(row)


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


def algorithm_1(run, phase, cycles, episodes_per_cycle, schedule=which_modules_learn, converged=None):
    """Alternating Master-Worker training (MAPS §3.7, Algorithm 1 / alg:joint-training).

    Each cycle plays `episodes_per_cycle` episodes on the "phase1" env (one learner) or the
    "phase2" one (cfg.learners), a batch of cfg.episodes_per_update at a time (App. A: "Every 2
    Episodes"; Algorithm 1 as printed updates after every episode; a cycle's last batch may be
    smaller), logs each episode and runs UpdatePPO on the modules `schedule(cycle)` names after
    every batch; then run.end_stage() writes the checkpoint. cycles: the cycle numbers to run (a
    resumed run starts mid-way, mid-cycle too, at progress["stage_episodes"]).
    converged(successes) -> bool: Phase 1's criterion, on the stage's successes so far. It is
    checked after each episode in episode order once the batch is back; the episodes after the
    first one that satisfies it are dropped, unlogged and unlearned from, and the stage ends
    after the update on the rest, as if it had been checked while playing episode by episode.
    The comments are Algorithm 1's line numbers, counted as the algorithmic package prints them
    (end-if and end-for lines too); lines 1-4 are runfolder.Run's, line 20's E.Reset() opens
    each run_episode.
    """
    cfg, progress = run.cfg, run.progress
    for cycle in cycles:                                                        # line 5
        learn_master, learn_workers = schedule(cycle)
        learn_master = learn_master and cfg.master         # --no-master (ours): the Master never learns
        run.announce(phase, cycle, learn_master, learn_workers)
        stop = False
        while progress["stage_episodes"] < episodes_per_cycle and not stop:     # line 6, a batch at a time
            size = min(cfg.episodes_per_update, episodes_per_cycle - progress["stage_episodes"])
            episodes = run.play(phase, size, learn_master, learn_workers)        # lines 7-8
            for n, episode in enumerate(episodes):
                run.log_episode(phase, cycle, episode)                           # lines 9-12: c and S
                if converged is not None:
                    progress["successes"].append(episode["stats"]["success"])
                    stop = converged(progress["successes"])
                    if stop:
                        episodes = episodes[:n + 1]
                        break
            update_ppo(run, collate(episodes), phase, cycle)                     # lines 13-19
        if converged is not None:          # how long Phase 1 ran and whether it converged (summary.json)
            progress.update(phase1_episodes=progress["stage_episodes"], phase1_converged=stop)
        run.end_stage()


def phase1(run):
    """Phase 1 of the incremental protocol (MAPS §3.7.1): "Train with 1 learning agent until
    convergence", before Phase 2 adds two more (Algorithm 1 with cfg.learners).

    One cycle of joint updates with one learner (logged as cycle -1), stopped as soon as the
    success rate over the last cfg.phase1_window episodes reaches cfg.phase1_target, or after
    cfg.phase1_max_episodes. The paper gives neither criterion nor budget: both are ours.
    """
    cfg = run.cfg

    def converged(successes):
        window = successes[-cfg.phase1_window:]
        return len(successes) >= cfg.phase1_window and bool(np.mean(window) >= cfg.phase1_target)
    algorithm_1(run, "phase1", [-1], cfg.phase1_max_episodes, joint, converged)
    run.shorten(cfg.phase1_max_episodes - run.progress["phase1_episodes"])     # the bar's total


# --- the whole run ---------------------------------------------------------------------------------
def train(cfg, resume=False, make_player=Player):
    """Run the protocol: Phase 1 (if cfg.phase1), then Algorithm 1 with cfg.learners learners.
    resume=True continues cfg.out's checkpoint from its last save. Writes the run folder (an --out
    that already holds a run is refused unless cfg.force) and returns summary.json's content."""
    run = Run(cfg, make_player, resume)        # Algorithm 1, lines 1-4, and the plumbing (runfolder.py)
    phase1_episodes = run.progress["phase1_episodes"] if run.progress["stage"] else cfg.phase1_max_episodes
    with run.going(cfg.phase1 * phase1_episodes + cfg.cycles * cfg.episodes_per_cycle):
        if cfg.phase1 and run.progress["stage"] == 0:
            phase1(run)
        schedule = which_modules_learn if cfg.schedule == "alternate" else joint
        algorithm_1(run, "phase2", range(run.progress["stage"] - int(cfg.phase1), cfg.cycles), cfg.episodes_per_cycle,
                    schedule)
    return run.summary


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
