"""train.py with the research switches: the investigation's options, the levers, the diagnostics and
the imitation (docs/investigation.md, docs/levers.md, docs/deviations.md). None is the paper's
method and each is off by default, so with none given this trains exactly as train.py does.

    python -m research.train --preset paper --imitate                 # DAgger on the rule policy
    python -m research.train --scenarios splits/train.json --central-value --prioritized-scenarios
    python -m research.train --worker-reward team                     # every Worker paid Eq. 8
    python -m research.train --scenarios fresh                        # a new configuration every episode
    python -m research.train --master-arch set                        # the set (attention) Master
    python -m research.train --help                                   # every flag, train.py's too

Config is train.Config with the research fields; Trainer is train.Trainer with the switches in
the methods where they act: the networks (research/networks.py), the envs (the scenario file, the
route observation, the set Master's tokens, the team reward), what each episode plays
(prioritized configurations, a varying number of learners, a fresh configuration) and what each
update trains (a differentiable proto-plan, a centralized value, the Master's own entropy bonus).
--imitate runs research/imitate.py's DAgger in place of Algorithm 1.
"""
import dataclasses
import os
import sys

import numpy as np
import torch

import env as E
import scenarios as S
import train as T
import vector_env as V
from evaluate import env_classes, load_run
from research.imitate import IMITATE_ROUND, imitate
from research.networks import ThroughProtoPlan, make_networks
from research.sampler import PrioritizedSampler
from tools import generator
from train import ConfigError, entry_point, fail, option, parse_run_args, run_command, validate

TEST_SPLIT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "splits", "test.json")


@dataclasses.dataclass
class Config(T.Config):
    """train.Config and the research switches, each off by default."""
    # the investigation (docs/investigation.md)
    worker_reward: str = option("own", "Worker reward: own (Eq. 7) or team (the Master's, Eq. 8; ours)",
                                choices=("own", "team"))
    master_ent_coef: float = option(-1.0, "the Master's own entropy bonus; < 0: the same as --ent-coef (ours)",
                                    "(-inf, inf)")
    fixed_master_std: bool = option(False, "the Master's log-std stays at --log-std-init, never trained: its "
                                    "exploration noise cannot grow under the entropy bonus (ours)")
    squash: bool = option(False, "Master samples u ~ N(mean, std) and sends z = tanh(u), SAC-style (ours)")
    anneal_lr: bool = option(False, "decay the step size linearly towards 0 over the run's episodes (SB3's linear "
                             "schedule, CleanRL's --anneal-lr; ours)")
    # the levers (docs/levers.md)
    differentiable_proto: bool = option(False, "the Workers' PPO loss also trains the Master's policy through z "
                                        "(DIAL, Foerster et al. 2016; CommNet, Sukhbaatar et al. 2016; ours)")
    central_value: bool = option(False, "the Workers' value network also reads s^M, with value normalization "
                                 "(MAPPO, Yu et al. 2022; ours)")
    prioritized_scenarios: bool = option(False, "draw configurations where recent episodes failed more often "
                                         "(prioritized level replay, Jiang et al. 2021; ours)")
    vary_learners: bool = option(False, f"each Phase 2 episode draws its number of learners from 1..{E.N_MAX} "
                                 "(ours, for the zero-shot test of §5.3); --learners stays the evaluation's")
    scenarios: str = option("", "train on this scenario JSON file (e.g. splits/train.json) instead of the 72 "
                            "configurations, the test split refused; or 'fresh': every episode a new configuration "
                            "drawn in the paper's ranges (tools.generator.draw), kept if it passes the gap and background "
                            "filters and is no test-split configuration, NOT checked for needing coordination "
                            "(ours)")
    init_from: str = option("", "start from the networks of this run folder (e.g. an --imitate run), the "
                            "Master's log-std reset to --log-std-init: demonstrations followed by RL (ours)")
    # beyond the paper (MAPS §5.4)
    master_arch: str = option("concat", "the Master's input: concat, the paper's fixed concatenation of N_max "
                              "vehicles (Eq. 2), or set, every vehicle a token with its presence, learner flag and "
                              "approach, read by self-attention and attention pooling, invariant to their order "
                              "(research/set_master.py; ours)", choices=("concat", "set"))
    # diagnostics, not the paper's method
    route_obs: bool = option(False, "diagnostic, not the paper's: every vehicle's observed state also carries its "
                             "route as a one-hot over env.TURNS (straight, left, right), 7 features instead of Eqs. "
                             "2-4's 4, in s^M and in each Worker's own state; only the input widths change (ours)")
    worker_sees_all: bool = option(False, "diagnostic, not the paper's: each Worker's policy (and value) also reads "
                                   "s^M, every vehicle's state, besides its own and z (ours)")
    imitate: bool = option(False, "instead of PPO, train Master and Workers end to end by imitating a "
                           "privileged teacher (--teacher; DAgger): the architecture's ceiling (ours)")
    imitate_episodes: int = option(600, "episodes of --imitate (ours)", "[1, inf)")
    imitate_round: int = option(IMITATE_ROUND, "episodes per DAgger round of --imitate: the first round is the "
                                "teacher's, a fit follows each (ours)", "[1, inf)")
    imitate_replay: int = option(0, "--imitate's fit: 0 refits every label so far after each round (DAgger's "
                                 "aggregate, a cost quadratic in the run); N > 0 keeps the newest N labels and takes "
                                 "--imitate-fit-steps minibatches drawn uniformly from them, a cost linear in the run, "
                                 "for runs of 10^5 episodes (ours)", "[0, inf)")
    imitate_fit_steps: int = option(300, "minibatches of each fit with --imitate-replay (ours)", "[1, inf)")
    imitate_label_share: float = option(1.0, "share of the states the learned policy visits that --imitate's teacher "
                                        "labels, drawn per episode and decision (the teacher's own round is labelled "
                                        "whole): below 1 the teacher's cost, most of a run's with the planner, falls "
                                        "in proportion (ours)", "(0, 1]")
    teacher: str = option("rule", "the policy --imitate copies: rule (tools.rule.rule_policy), planner "
                          "(tools.planner.planner_policy, privileged receding-horizon search) or planner-margin (the "
                          "planner keeping a gap of planner.MARGIN between vehicles) (ours)",
                          choices=("rule", "planner", "planner-margin"))

    GROUPS = {**T.Config.GROUPS, "research: the investigation (docs/investigation.md)": "worker_reward",
              "research: the levers (docs/levers.md)": "differentiable_proto",
              "research: beyond the paper (MAPS §5.4)": "master_arch",
              "research: diagnostics, not the paper's method": "route_obs"}

    def __post_init__(self):
        super().__post_init__()
        validate(self, [(self.teacher == "rule" or self.imitate, "--teacher is the policy --imitate copies: add --imitate"),
                        (self.master or not self.differentiable_proto,
                         "--differentiable-proto trains the Master: drop --no-master"),
                        (self.scenarios != FRESH or not self.prioritized_scenarios,
                         "--prioritized-scenarios scores a fixed set of configurations: not with --scenarios fresh"),
                        (self.cores == 1 or not self.prioritized_scenarios,
                         "--prioritized-scenarios draws in the process that plays: not with --cores 2"),
                        (self.master_arch == "concat" or not self.set_clashes(),
                         f"--master-arch set: not with {', '.join(self.set_clashes())}")])
        if self.scenarios and self.scenarios != FRESH:
            training_scenarios(self.scenarios)

    def set_clashes(self):
        """The switches given that --master-arch set does not take: --squash and --route-obs change
        the Master's network or input, --central-value and --worker-sees-all size s^M in a Worker
        as the paper's (LeverWorker), --imitate fits maps.Master's policy_net, and
        --differentiable-proto is untried with it."""
        switches = ("squash", "route_obs", "central_value", "worker_sees_all", "differentiable_proto", "imitate")
        return ["--" + name.replace("_", "-") for name in switches if getattr(self, name)]


FRESH = "fresh"     # --scenarios fresh: a new configuration every episode (fresh_configurations)


def training_scenarios(path):
    """The configurations of a --scenarios file; ConfigError (one line) if it cannot be read or if
    it is the test split: the same file, or any configuration of it (a copy, a subset, renamed, rotated,
    mirrored, or with vehicles of the same role listed in another order)."""
    try:
        scenarios = S.load_scenarios(path)
    except (S.ScenarioError, UnicodeDecodeError) as e:
        raise ConfigError(None, f"--scenarios {path}: not a scenario file ({e})") from None
    same_file = os.path.isfile(TEST_SPLIT) and os.path.samefile(path, TEST_SPLIT)
    test = S.load_scenarios(TEST_SPLIT) if os.path.isfile(TEST_SPLIT) else []
    shared = generator.shared_configurations(scenarios, test)   # as canonical forms: rotated, mirrored, reordered
    if same_file or shared:
        what = "is" if same_file else f"shares {shared} configurations with"
        raise ConfigError(None, f"--scenarios {path}: {what} the test split (splits/test.json), which is never "
                          "trained on")
    return scenarios


def held_out_forms():
    """The canonical forms (tools.generator.canonical) of the test split's configurations: what a
    fresh draw must not be (none if the file is not there)."""
    return {generator.canonical(s) for s in S.load_scenarios(TEST_SPLIT)} if os.path.isfile(TEST_SPLIT) else set()


def fresh_stream(seed, episode):
    """The tools.generator.draw stream of episode number `episode`'s fresh configuration (ours): the
    fourth word of SeedSequence([seed, episode]) (train.episode_streams uses the first two,
    Trainer.job the third) with its top bit set, so it is never one of the 32-bit seeds the splits
    were drawn from (splits/72.json: 72, test.json: 1000, train.json: 0, fresh.json: 2000)."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(4, np.uint64)[3]) | 1 << 63


def fresh_configurations(seed, episodes, refused):
    """Each episode's fresh configuration (--scenarios fresh, ours): of draws 0, 1, 2, ... of its
    stream (fresh_stream; five vehicles in the paper's ranges, the first three learners), the
    first that passes the cheap filters (tools.generator.cheap_rejections: no two vehicles of an
    approach closer than 10 m, no background collision alone) and whose canonical form is not in
    `refused` (the test split's: held_out_forms). Whether it needs coordination is not checked (that
    search costs about 0.2 s a configuration), so many are solved by a simple behaviour. Each
    round takes every pending episode to its next draw with no gap (scenarios.validate, cheap)
    and drives their background traffic in one batch; an episode's answer depends on its own
    stream alone: the same in any batch, for any --lockstep. Named f<episode>-<draw>."""
    draws, chosen = dict.fromkeys(episodes, -1), {}
    while len(chosen) < len(draws):
        pending, candidates = [e for e in draws if e not in chosen], []
        for e in pending:
            while True:
                draws[e] += 1
                candidate = generator.draw(fresh_stream(seed, e), draws[e])
                try:
                    candidates.append(S.validate(candidate))
                    break
                except S.ScenarioError:      # the gap filter
                    pass
        for e, candidate, failed in zip(pending, candidates, generator.cheap_rejections(candidates)):
            if not failed and generator.canonical(candidate) not in refused:
                chosen[e] = dataclasses.replace(candidate, name=f"f{e}-{draws[e]}")
    return [chosen[e] for e in episodes]


class TeamReward:
    """The env with every Worker paid the Master's Eq. 8 reward instead of its own Eq. 7
    (--worker-reward team, a credit-assignment variant; ours)."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, **kwargs):
        return self.env.reset(**kwargs)

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        team = np.broadcast_to(np.asarray(reward["master"])[..., None], np.shape(reward["workers"])).copy()
        return obs, {**reward, "workers": team}, terminated, truncated, info


def copy_networks(run_dir, master, worker):
    """Load a MAPS run folder's networks into `master` and `worker` (--init-from); one error line
    if they do not fit."""
    _, source_master, source_worker = load_run(run_dir)
    try:
        master.load_state_dict(source_master.state_dict())
        worker.load_state_dict(source_worker.state_dict())
    except RuntimeError:
        fail(f"--init-from {run_dir}: its networks do not fit this config (proto-dim, obs-norm, squash, central-value, "
             "route-obs and master-arch must match)")


class Trainer(T.Trainer):
    """train.Trainer with the research switches of cfg (a research Config)."""

    def __init__(self, cfg, resume=False):
        self.fresh = cfg.scenarios == FRESH     # every episode's configuration drawn by play
        self.configs = training_scenarios(cfg.scenarios) if cfg.scenarios and not self.fresh else S.configurations()
        self.refused = held_out_forms() if self.fresh else set()
        self.sampler = PrioritizedSampler(len(self.configs)) if cfg.prioritized_scenarios else None
        self.drawn = {}                 # episode number: the configuration index the sampler drew for it
        super().__init__(cfg, resume)
        if cfg.vary_learners:           # one env per k, for the episodes that draw it (job)
            self.envs.update({k: self.make_env(k) for k in range(1, E.N_MAX + 1)})

    def make_networks(self):
        """research/networks.py's networks; --init-from's copied in, --fixed-master-std's frozen."""
        cfg = self.cfg
        master, worker = make_networks(dataclasses.asdict(cfg))
        if cfg.init_from:               # demonstrations (an --imitate run) followed by RL
            copy_networks(cfg.init_from, master, worker)
            with torch.no_grad():       # exploration restarts from --log-std-init (imitation never trains it)
                master.log_std.fill_(cfg.log_std_init)
        if cfg.fixed_master_std:        # no gradient reaches it, so Adam leaves it where it starts
            master.log_std.requires_grad_(False)
        return master, worker

    def env_classes(self):
        """(highway-env class, vector env class) that observe as the run's Master and Workers read:
        evaluate.env_classes of its config (the set Master's tokens, every vehicle's route, or the paper's)."""
        return env_classes(dataclasses.asdict(self.cfg))

    def make_env(self, learners):
        env = self.env_classes()[0](self.configs, learners, self.cfg.master_reward)
        return TeamReward(env) if self.cfg.worker_reward == "team" else env

    def lockstep_env(self, env, width):
        venv = self.env_classes()[1](env.scenarios, env.n_learners, width, env.master_reward,
                                     autoreset_mode=V.AutoresetMode.DISABLED)
        return TeamReward(venv) if self.cfg.worker_reward == "team" else venv

    def job(self, phase, episode):
        """What the levers draw for episode number `episode` before it is played: the env it plays
        on (`phase`'s; with --vary-learners, Phase 2's with k drawn uniformly from 1..N_MAX) and
        its configuration (None: the env's reset draws it uniformly; with --prioritized-scenarios
        the sampler's, from the batches before). In episode order, from the third word of the
        episode's SeedSequence (train.episode_streams uses the first two): the same draws for any
        --lockstep."""
        cfg = self.cfg
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, episode]).generate_state(3, np.uint64)[2])
        env = int(rng.integers(1, E.N_MAX + 1)) if cfg.vary_learners and phase == "phase2" else phase
        if self.sampler is None:
            return env, None
        self.drawn[episode] = index = self.sampler.draw(rng, episode)
        return env, self.envs[env].scenarios[index]

    def play(self, phase, episodes, learn_master, learn_workers, scenarios=None):
        """train.Trainer.play for the episodes as the levers draw them (job; with --scenarios fresh
        each its fresh configuration, fresh_configurations): cfg.lockstep at a time, the episodes
        of one env together."""
        jobs = [self.job(phase, n) for n in episodes]
        if self.fresh:
            jobs = [(env, scenario) for (env, _), scenario in zip(jobs, self.draw_fresh(episodes))]
        results = [None] * len(jobs)
        for start in range(0, len(jobs), self.cfg.lockstep):
            group = range(start, min(start + self.cfg.lockstep, len(jobs)))
            for env in dict.fromkeys(jobs[n][0] for n in group):
                members = [n for n in group if jobs[n][0] == env]
                played = super().play(env, [episodes[n] for n in members], learn_master, learn_workers,
                                      [jobs[n][1] for n in members])
                for n, result in zip(members, played):
                    results[n] = result
        return results

    def draw_fresh(self, episodes):
        """The fresh configurations of these episode numbers (--scenarios fresh; fresh_configurations)."""
        return fresh_configurations(self.cfg.seed, list(episodes), self.refused)

    def update(self, episodes, phase, cycle):
        """--anneal-lr: both optimizers step with lr x the share of the run's episodes still to come
        when the batch started. --prioritized-scenarios: the outcomes of the batch's logged episodes
        (the last ones the run counted) update their configurations' scores. Then train.Trainer.update."""
        cfg = self.cfg
        if cfg.anneal_lr:
            total = cfg.phase1 * cfg.phase1_max_episodes + cfg.cycles * cfg.episodes_per_cycle
            for group in (*self.master_opt.param_groups, *self.worker_opt.param_groups):
                group["lr"] = cfg.learning_rate * (1 - (self.run.progress["episode"] - len(episodes)) / total)
        if self.sampler is not None:
            last = self.run.progress["episode"]
            for number, episode in zip(range(last - len(episodes) + 1, last + 1), episodes):
                self.sampler.record(self.drawn.pop(number), episode["stats"]["success"], number)
        super().update(episodes, phase, cycle)

    def ppo(self, module, net, optimizer, batch):
        """--master-ent-coef for the Master; for the Workers --differentiable-proto's model (and both
        optimizers) and --central-value's value normalization."""
        if module == "master":
            ent = {} if self.cfg.master_ent_coef < 0 else {"ent_coef": self.cfg.master_ent_coef}
            return super().ppo(module, net, optimizer, batch, **ent)
        if self.cfg.differentiable_proto:     # lever a: the Workers' loss trains the Master through z
            net, optimizer = ThroughProtoPlan(self.master, self.worker), [self.worker_opt, self.master_opt]
        return super().ppo(module, net, optimizer, batch, value_norm=self.worker.value_norm)

    def state_dict(self):
        return {**super().state_dict(), **({"sampler": self.sampler.state_dict()} if self.sampler else {})}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        if self.sampler is not None:
            self.sampler.load_state_dict(state["sampler"])


def train(cfg, resume=False):
    """train.train with the research trainer, or --imitate's one stage of DAgger (research/imitate.py)."""
    if not cfg.imitate:
        return T.train(cfg, resume, Trainer)
    trainer = Trainer(cfg, resume)
    with trainer.run.going(cfg.imitate_episodes):
        if trainer.run.progress["stage"] == 0:
            imitate(trainer)
            trainer.run.end_stage()
    return trainer.run.summary


def parse_args(argv):
    """(config, resume?, json?) from the command line: train.py's flags and the research switches,
    on top of the studies' recipe (--preset recipe) unless another preset is named."""
    return parse_run_args(argv, Config, T.PRESETS, "recipe", "Train MAPS with the research switches "
                          "(docs/levers.md).", prog="python -m research.train")


@entry_point
def main(argv=None):
    V.check_against_highway(S.configurations())    # as train.py: the vector env plays PPO's and --imitate's episodes
    return run_command(argv, parse_args, train, T.schedule_name)


if __name__ == "__main__":
    sys.exit(main())
