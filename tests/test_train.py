"""Tests for train.py: Algorithm 1's schedule (MAPS §3.7, Algorithm 1 / alg:joint-training), where
run_episodes ends each learner's path and bootstraps, Phase 1's early stop (§3.7.1), the run
folder, seeding, resume after Ctrl-C, the CLI's one-line errors and what it prints.

Every run here is the smoke preset: Phase 1 of up to 4 episodes, then 3 cycles x 4 episodes,
one PPO update every 2 episodes (App. A: "Every 2 Episodes"), i.e. 2 updates per stage.
"""
import csv
import dataclasses
import json
import os
import random
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import train
from conftest import assert_same, like_a_terminal
from maps import Master, Worker, worker_obs
from ppo import RolloutBuffer

REPO = Path(__file__).resolve().parent.parent
SMOKE = train.PRESETS["smoke"]
EPISODE_COLUMNS = ["episode", "phase", "cycle", "scenario", "success", "collision", "reward",
                   "master_reward", "travel_time", "steps"]


def smoke(out, **overrides):
    return train.Config(**{**SMOKE, **overrides}, out=str(out))


def rows(run):
    with open(Path(run) / "episodes.csv") as f:
        return list(csv.DictReader(f))


def updates(run):
    with open(Path(run) / "updates.jsonl") as f:
        return [json.loads(line) for line in f]


def load(run):
    return torch.load(Path(run) / "checkpoint.pt", weights_only=True)


def run_script(*args):
    """`python train.py ARGS` from the repository root, as a user runs it."""
    return subprocess.run([sys.executable, "train.py", *args], cwd=REPO, capture_output=True, text=True, timeout=300)




@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """One uninterrupted smoke run (seed 42), shared by the tests that only read it."""
    out = tmp_path_factory.mktemp("smoke")
    return out, train.train(smoke(out))


# --- Algorithm 1's schedule ------------------------------------------------------------------------
def spy_on_updates(monkeypatch, snapshot=None):
    """Record each UpdatePPO call as (phase, cycle, Master updated?, Workers updated?); with
    `snapshot(t)`, also what it returns before and after the call."""
    calls, update = [], train.Trainer.update

    def spy(t, episodes, phase, cycle):
        before = snapshot(t) if snapshot else None
        update(t, episodes, phase, cycle)
        calls.append(((phase, cycle, episodes[0]["master"] is not None, episodes[0]["workers"] is not None),
                      before, snapshot(t) if snapshot else None))
    monkeypatch.setattr(train.Trainer, "update", spy)
    return calls


def stages(calls):
    """The distinct (phase, cycle, Master?, Workers?) of the recorded updates, in order."""
    return list(dict.fromkeys(call for call, _, _ in calls))


def test_which_modules_learn_is_algorithm_1_lines_13_to_19():
    """Algorithm 1 / alg:joint-training, lines 13-19: cycle 0 updates both ("Joint"), cycle mod 2
    = 0 the Master only, otherwise the Workers only. (update the Master?, update the Workers?)"""
    assert [train.which_modules_learn(c) for c in range(6)] == [
        (True, True), (False, True), (True, False), (False, True), (True, False), (False, True)]


@pytest.mark.slow
def test_schedule_is_phase1_joint_then_cycle0_joint_odd_cycles_workers_even_cycles_master(tmp_path, monkeypatch):
    """The whole run: Phase 1 (§3.7.1) first, jointly, then Algorithm 1's cycles, two UpdatePPO
    calls each (4 episodes, one update every 2)."""
    calls = spy_on_updates(monkeypatch)
    train.train(smoke(tmp_path / "a", cycles=5))
    assert stages(calls) == [
        ("phase1", -1, True, True),
        ("phase2", 0, True, True),     # joint
        ("phase2", 1, False, True),    # Workers only
        ("phase2", 2, True, False),    # Master only
        ("phase2", 3, False, True),
        ("phase2", 4, True, False),
    ]
    assert [c for c, _, _ in calls].count(("phase2", 3, False, True)) == 2
    calls.clear()
    train.train(smoke(tmp_path / "b", phase1=False, cycles=2))
    assert stages(calls) == [("phase2", 0, True, True), ("phase2", 1, False, True)]


@pytest.mark.slow
def test_frozen_module_keeps_its_weights_master_in_cycle_1_workers_in_cycle_2(tmp_path, monkeypatch):
    """The alternation of §3.7 ("freezing the Master ... freezing the Workers"): every update of
    cycle 1 must leave every Master parameter (log_std included) bit-identical and every update
    of cycle 2 every Worker parameter, while Phase 1 and cycle 0 move both."""
    params = lambda net: [p.detach().clone() for p in net.parameters()]
    calls = spy_on_updates(monkeypatch, lambda t: {"master": params(t.master), "worker": params(t.worker)})
    train.train(smoke(tmp_path))
    changed = {}
    for (_, cycle, _, _), before, after in calls:
        for net in ("master", "worker"):
            moved = not all(torch.equal(b, a) for b, a in zip(before[net], after[net]))
            changed.setdefault(cycle, {"master": False, "worker": False})[net] |= moved
    assert changed == {-1: {"master": True, "worker": True},      # Phase 1: joint
                       0: {"master": True, "worker": True},       # cycle 0: joint
                       1: {"master": False, "worker": True},      # Workers only
                       2: {"master": True, "worker": False}}      # Master only


# --- run_episodes: where each learner's path ends, and the bootstrap at the time limit -------------
class ScriptedEnv:
    """Two learners in one row on the interface of vector_env.VectorIntersectionEnv (no
    autoreset): learner 0 arrives on step 2; on step 3 learner 1, still driving, is cut by the time
    limit (truncated) or arrives too (terminated). s^M and the kinematics are fixed random numbers,
    a different set after every step."""

    n_learners, num_envs, scenarios = 2, 1, [None]

    def __init__(self, terminated):
        self.terminated, self.rng = terminated, np.random.default_rng(0)

    def observe(self):
        return {"master": self.rng.normal(size=(1, 20)).astype(np.float32),
                "workers": self.rng.normal(size=(1, 2, 4)).astype(np.float32)}

    def reset(self, seed=None, options=None):    # gymnasium's signature
        self.steps, self.last, self.running = 0, self.observe(), np.ones(1, bool)
        return self.last, {}

    def step(self, actions):
        self.steps += 1
        arrived = np.array([self.steps >= 2, self.steps == 3 and self.terminated])
        active = np.array([self.steps <= 2, True])
        info = {"active": active, "arrived": arrived, "crashed": np.zeros(2, bool), "scenario": "scripted",
                "success": bool(arrived.all()), "collision": False, "travel_time": np.array([2.0, 3.0]),
                "episode_reward": 0.0, "episode_master_reward": 0.0, "steps": self.steps}
        self.last = self.observe()
        reward = {"master": np.array([-5.0]), "workers": np.where(arrived, 50.0, -5.0)[None]}
        terminated, truncated = self.steps == 3 and self.terminated, self.steps == 3 and not self.terminated
        self.running[0] = not (terminated or truncated)
        return self.last, reward, np.array([terminated]), np.array([truncated]), {k: np.array([v]) for k, v in info.items()}


def test_discounted_returns_by_hand_stand_still_where_a_learner_does_not_drive():
    """What RewardScale's statistics take in: G_t = gamma * G_{t-1} + r_t along a path, learner by
    learner, unchanged on the steps a learner is off the road (gamma 0.5)."""
    rewards = np.array([[1.0, -5.0], [2.0, 50.0], [4.0, 9.0]])
    active = np.array([[True, True], [True, True], [True, False]])
    np.testing.assert_array_equal(train.discounted_returns(rewards[:, 0], 0.5), [1.0, 2.5, 5.25])
    np.testing.assert_array_equal(train.discounted_returns(rewards, 0.5, active), [[1.0, -5.0], [2.5, 47.5], [5.25, 47.5]])


class RecordingBuffer(RolloutBuffer):
    """A RolloutBuffer that records each finish_path as (steps stored so far, last_value, terminated)."""

    def __init__(self):
        super().__init__(0.99, 0.95)
        self.finished = []

    def finish_path(self, last_value=0.0, terminated=True):
        self.finished.append((len(self), last_value, terminated))
        super().finish_path(last_value, terminated)


def play_scripted(terminated, no_master=False):
    torch.manual_seed(0)
    master, worker, env = Master(), Worker(), ScriptedEnv(terminated)
    buffers = {"master": RecordingBuffer(), "workers": [RecordingBuffer(), RecordingBuffer()]}
    train.run_episodes(env, master, worker, [buffers], [train.episode_streams(0, 1)], use_master=not no_master)
    return master, worker, {k: v[0] for k, v in env.last.items()}, buffers


def test_a_learner_that_arrives_ends_its_path_there_with_no_bootstrap():
    """§3.5.3: a learner's episode ends when it arrives (or crashes): its path is finished at
    that step with V = 0, while the episode goes on for the others."""
    for terminated in (True, False):
        _, _, _, buffers = play_scripted(terminated)
        assert buffers["workers"][0].finished == [(2, 0.0, True)]
        assert len(buffers["workers"][0]) == 2 and len(buffers["workers"][1]) == 3


def test_a_terminated_episode_finishes_every_open_path_with_no_bootstrap():
    """The episode ended (every learner arrived): V(s_T) = 0 for the Master and the last Worker."""
    _, _, _, buffers = play_scripted(terminated=True)
    assert buffers["master"].finished == [(3, 0.0, True)]
    assert buffers["workers"][1].finished == [(3, 0.0, True)]


def test_truncation_bootstraps_the_master_with_v_m_and_each_open_worker_with_the_masters_mean_z():
    """Cut by the time limit (MAX_STEPS, §3.5.3): the paths did not end, so they are bootstrapped,
    the Master with V_M(s_T) and the learner still driving with V_W(s^W_T) read with the Master's
    mean z at s_T (not a sampled one); with --no-master, with z = 0."""
    master, worker, last, buffers = play_scripted(terminated=False)
    m_obs = torch.as_tensor(last["master"])
    with torch.no_grad():
        v_master = master.value(m_obs).item()
        v_workers = worker.value(worker_obs(last["workers"], master(m_obs)))
        v_zero = worker.value(worker_obs(last["workers"], torch.zeros(4)))
    assert buffers["master"].finished == [(3, v_master, False)]
    assert buffers["workers"][1].finished == [(3, v_workers[1].item(), False)]
    assert v_workers[1].item() != v_zero[1].item()
    _, _, _, buffers = play_scripted(terminated=False, no_master=True)
    assert buffers["workers"][1].finished == [(3, v_zero[1].item(), False)]


# --- Phase 1 (§3.7.1): until convergence ---------------------------------------------------------
@pytest.mark.slow
def test_phase1_stops_once_the_window_reaches_the_target_and_phase2_starts(tmp_path, monkeypatch):
    """Phase 1 converges when the success rate over the last --phase1-window episodes reaches
    --phase1-target: with successes 0, 1, 1, 1, 0, ... a window of 3 at target 1 is reached on the
    4th episode, not before (the first 3 hold a failure) and not at the window's first fill. Phase 1
    then updates at once (its buffer holds 1 episode), and Phase 2 starts at episode 5."""
    script, run_episode = iter([0, 1, 1, 1] + [0] * 100), train.run_episodes

    def scripted(*args, **kwargs):
        stats, seen = run_episode(*args, **kwargs)
        return [{**s, "success": next(script)} for s in stats], seen
    monkeypatch.setattr(train, "run_episodes", scripted)
    cfg = smoke(tmp_path, phase1_window=3, phase1_target=1.0, phase1_max_episodes=20, cycles=1)
    summary = train.train(cfg)
    eps = rows(tmp_path)
    assert [r["phase"] for r in eps] == ["phase1"] * 4 + ["phase2"] * 4
    assert [(u["phase"], u["episode"]) for u in updates(tmp_path)] == [
        ("phase1", 2), ("phase1", 4), ("phase2", 6), ("phase2", 8)]
    assert load(tmp_path)["progress"]["phase1_episodes"] == 4
    assert summary["phase1_converged"] is True and summary["phase1_episodes"] == 4


@pytest.mark.slow
def test_phase1_that_never_converges_runs_its_whole_budget(tmp_path):
    """A window longer than the budget: Phase 1 cannot converge, so it plays all
    --phase1-max-episodes (a target above 1 is refused)."""
    summary = train.train(smoke(tmp_path, phase1_window=6, phase1_target=0.0, phase1_max_episodes=5, cycles=1))
    assert summary["phase1_converged"] is False and summary["phase1_episodes"] == 5
    assert [r["phase"] for r in rows(tmp_path)] == ["phase1"] * 5 + ["phase2"] * 4


# --- the run folder --------------------------------------------------------------------------------
@pytest.mark.slow
def test_smoke_run_writes_config_episodes_updates_checkpoint_curves_and_summary(smoke_run):
    """A run folder as train.py's docstring promises: the resolved config, one CSV row
    per episode (Algorithm 1, line 12: "Record episode statistics"), one JSON line per PPO update
    with CleanRL-style prefixed keys, a weights_only checkpoint, Fig. 4-style curves and the
    summary with Algorithm 1's collision count c (line 10)."""
    out, summary = smoke_run
    cfg = smoke(out)
    assert json.loads((out / "config.json").read_text()) == dataclasses.asdict(cfg)

    with open(out / "episodes.csv") as f:
        assert next(csv.reader(f)) == EPISODE_COLUMNS
    eps = rows(out)
    phase1 = [r for r in eps if r["phase"] == "phase1"]
    phase2 = [r for r in eps if r["phase"] == "phase2"]
    assert 1 <= len(phase1) <= cfg.phase1_max_episodes
    assert [r["phase"] for r in eps] == ["phase1"] * len(phase1) + ["phase2"] * len(phase2)
    assert [int(r["episode"]) for r in eps] == list(range(1, len(eps) + 1))
    assert [int(r["cycle"]) for r in phase2] == [c for c in range(3) for _ in range(4)]
    assert all(r["success"] in "01" and r["collision"] in "01" for r in eps)
    # one learner in Phase 1: Eq. 8's min over a single active Worker is that Worker's Eq. 7 reward
    assert all(float(r["reward"]) == float(r["master_reward"]) for r in phase1)

    ups = updates(out)
    assert len(ups) == 2 * 4                # 4 stages x (4 episodes / 2 per update)
    assert {"master/entropy", "worker/approx_kl", "master/z_abs_mean"} <= set().union(*ups)
    for u in ups:                            # the log shows the schedule too
        learned = {k.split("/")[0] for k in u if "/" in k}
        assert learned == {1: {"worker"}, 2: {"master"}}.get(u["cycle"], {"master", "worker"}), u

    state = load(out)
    assert {"config", "master", "worker", "master_opt", "worker_opt"} <= state.keys()
    assert state["config"] == dataclasses.asdict(cfg)
    Master(proto_dim=cfg.proto_dim).load_state_dict(state["master"])     # the sizes fit (§3.6)
    Worker(proto_dim=cfg.proto_dim).load_state_dict(state["worker"])

    with Image.open(out / "curves.png") as im:
        assert im.format == "PNG"

    assert json.loads((out / "summary.json").read_text()) == summary
    assert summary["train_episodes"] == cfg.cycles * cfg.episodes_per_cycle == len(phase2)
    assert summary["train_collisions"] == sum(r["collision"] == "1" for r in phase2)
    assert summary["phase1_episodes"] == len(phase1)
    assert summary["wall_seconds"] > 0


@pytest.mark.slow
def test_same_seed_gives_byte_identical_episodes_csv_and_another_seed_does_not(smoke_run, tmp_path):
    """App. A fixes the seed (42) and §4.2.4 claims "deterministic reproducibility": one seed
    fixes torch's sampling, the PPO shuffles and the scenario draws."""
    out, _ = smoke_run
    train.train(smoke(tmp_path / "again"))
    train.train(smoke(tmp_path / "other", seed=43))
    reference = (out / "episodes.csv").read_bytes()
    assert (tmp_path / "again" / "episodes.csv").read_bytes() == reference
    assert (tmp_path / "other" / "episodes.csv").read_bytes() != reference


@pytest.mark.slow
def test_ctrl_c_mid_cycle_keeps_a_readable_checkpoint_and_resume_equals_the_uninterrupted_run(
        smoke_run, tmp_path, monkeypatch, capsys):
    """Ctrl-C in the fourth episode of cycle 1 (stage index 2, after one of its updates; episodes are
    logged when their batch of 2 is back, so its first 2 are in the log): exit 130,
    checkpoint.pt still loads with weights_only and holds the last finished stage; --resume cuts
    the logs back to it and replays, giving the uninterrupted run's episodes and updates and its
    networks, optimizers and RNG streams bit for bit (train.py docstring: "the same numbers as a
    run that was never interrupted")."""
    out_a, _ = smoke_run
    out_b = tmp_path / "b"
    before_cycle_1 = load(out_a)["progress"]["phase1_episodes"] + 4      # Phase 1, then cycle 0
    played, run_episode = [], train.run_episodes

    def interrupting_episode(venv, master, worker, buffers, *args, **kwargs):   # a batch's episodes at once
        if len(played) + len(buffers) > before_cycle_1 + 3:
            raise KeyboardInterrupt
        played.extend([1] * len(buffers))
        return run_episode(venv, master, worker, buffers, *args, **kwargs)

    monkeypatch.setattr(train, "run_episodes", interrupting_episode)
    with pytest.raises(SystemExit) as exit_:
        train.train(smoke(out_b))
    monkeypatch.undo()
    assert exit_.value.code == 130
    assert f"--resume {out_b}" in capsys.readouterr().err

    state = load(out_b)
    assert state["progress"]["stage"] == 2
    n_phase1 = state["progress"]["phase1_episodes"]
    assert state["progress"]["episode"] == n_phase1 + 4
    assert len(rows(out_b)) == n_phase1 + 4 + 2       # the interrupted stage's first batch is in the log

    cfg, resume, _ = train.parse_args(["--resume", str(out_b)])
    assert resume and cfg == smoke(out_b)
    train.train(cfg, resume=True)
    assert (out_b / "episodes.csv").read_bytes() == (out_a / "episodes.csv").read_bytes()
    assert (out_b / "updates.jsonl").read_bytes() == (out_a / "updates.jsonl").read_bytes()
    a, b = load(out_a), load(out_b)
    for key in ("master", "worker", "master_opt", "worker_opt", "rng"):
        assert_same(a[key], b[key], key)


# --- the random streams of an episode, and what a run's numbers depend on ------------------
def test_an_episodes_streams_depend_on_the_seed_and_its_number_alone():
    """episode_streams(seed, n): the same pair for the same (seed, n), another for another n or
    seed; a Generator, not torch's global RNG, so drawing elsewhere changes nothing."""
    def draws(seed, n):
        env_seed, generator = train.episode_streams(seed, n)
        torch.rand(5)                               # the global RNG moves; the episode's does not care
        return env_seed, torch.rand(3, generator=generator).tolist()
    assert draws(42, 7) == draws(42, 7)
    assert len({str(draws(42, 7)), str(draws(42, 8)), str(draws(43, 7))}) == 3


def test_master_and_worker_sample_from_the_generator_they_are_given():
    """Master.act / Worker.act(generator=g): two generators in the same state give the same
    samples, and the global RNG's state plays no part."""
    master, worker, m_obs = Master(), Worker(), torch.randn(20)
    samples = []
    for global_seed in (0, 1):
        torch.manual_seed(global_seed)
        g = torch.Generator().manual_seed(5)
        z = master.act(m_obs, generator=g)[0]
        a = worker.act(worker_obs(torch.randn(3, 4), z), generator=g)[0]
        samples.append((z, a, torch.rand(1, generator=g)))
    assert_same(samples[0], samples[1], "samples")


@pytest.mark.slow
def test_lockstep_plays_a_batch_at_once_and_each_episode_keeps_its_own_draws(tmp_path):
    """--lockstep 4: a batch's 4 episodes in lockstep on the vector env, the forward passes batched.
    Each episode still draws from its own streams (train.episode_streams), so the configurations
    are the ones played one at a time, in the same order; the batched forward passes round within
    a few ulps of the one-row passes, so the learning statistics agree to 4 digits."""
    runs = {}
    for lockstep in (1, 4):
        runs[lockstep] = tmp_path / f"lockstep{lockstep}"
        train.train(smoke(runs[lockstep], episodes_per_update=4, lockstep=lockstep))
    assert [r["scenario"] for r in rows(runs[1])] == [r["scenario"] for r in rows(runs[4])]
    for one, four in zip(updates(runs[1]), updates(runs[4]), strict=True):
        assert one.keys() == four.keys()
        for key in ("master/value_loss", "worker/value_loss"):
            if one.get(key) is None:                    # an update where only the Workers learn
                assert four.get(key) is None, key
            else:
                assert four.get(key) == pytest.approx(one.get(key), rel=1e-4), key


def without_seconds(progress):
    return {k: v for k, v in progress.items() if not k.endswith("seconds")}


def assert_same_run(a, b):
    """Two run folders hold the same run: episodes.csv and updates.jsonl byte for byte, and the
    checkpoint's networks, optimizers, statistics, PPO generator and counters bit for bit."""
    for name in ("episodes.csv", "updates.jsonl"):
        assert (Path(a) / name).read_bytes() == (Path(b) / name).read_bytes(), name
    state_a, state_b = load(a), load(b)
    sampler = {"sampler"} & state_a.keys()                  # --prioritized-scenarios' state
    assert state_a.keys() == state_b.keys() == {"config", "master", "worker", "reward_scale", "master_opt",
                                                "worker_opt", "progress", "rng", "ahead", *sampler}
    for key in ("master", "worker", "reward_scale", "master_opt", "worker_opt", "rng", "ahead", *sampler):
        assert_same(state_a[key], state_b[key], key)
    assert without_seconds(state_a["progress"]) == without_seconds(state_b["progress"])


# batches of 3 episodes and a cycle's last of 2, both normalizations, the alternating schedule
BATCHES = dict(episodes_per_update=3, episodes_per_cycle=5, obs_norm=True, reward_norm=True)


@pytest.mark.slow
def test_a_run_depends_on_its_seed_and_lockstep_alone(tmp_path, monkeypatch):
    """The numbers are the seed's and --lockstep's: a run whose global RNGs (Python's, NumPy's,
    torch's) are drawn from before every group of episodes it plays, and that writes its checkpoint
    after every batch, is the plain run: the same episodes.csv, updates.jsonl and final weights,
    episodes played one at a time (--lockstep 1) or a batch of 3 at once (--lockstep 3). Phase 1
    converges on its first episode (window 1, target 0), in the middle of a batch whose other two
    episodes are dropped, in either."""
    groups, lockstep_env = [], train.Trainer.lockstep_env

    def disturbed_play(self, env, width):           # right before each group of episodes is played
        groups.append(width)
        random.random(), np.random.random(), torch.rand(1)
        return lockstep_env(self, env, width)
    for lockstep, sizes in ((1, [1] * 18), (3, [3] + [3, 2] * 3)):
        base = dict(BATCHES, lockstep=lockstep, phase1_window=1, phase1_target=0.0)
        plain, disturbed = smoke(tmp_path / f"{lockstep}", **base), smoke(tmp_path / f"{lockstep}-disturbed", **base,
                                                                          checkpoint_seconds=0.0)
        train.train(plain)
        with monkeypatch.context() as patch:
            patch.setattr(train.Trainer, "lockstep_env", disturbed_play)
            groups.clear()
            train.train(disturbed)
        assert groups == sizes
        assert_same_run(plain.out, disturbed.out)
        assert [r["phase"] for r in rows(plain.out)] == ["phase1"] + ["phase2"] * 15
        assert [u["episode"] for u in updates(plain.out)] == [1, 4, 6, 9, 11, 14, 16]


def train_interrupted(monkeypatch, cfg, at_update, run=train.train):
    """run(cfg) (train.train) stopped by Ctrl-C during its `at_update`-th PPO update; returns the
    SystemExit (train's own Trainer.update is back in place afterwards)."""
    calls, update = [], train.Trainer.update

    def interrupting_update(*args):
        calls.append(1)
        if len(calls) == at_update:
            raise KeyboardInterrupt
        return update(*args)
    monkeypatch.setattr(train.Trainer, "update", interrupting_update)
    with pytest.raises(SystemExit) as exit_:
        run(cfg)
    monkeypatch.setattr(train.Trainer, "update", update)
    return exit_.value


@pytest.mark.slow
def test_checkpoints_within_a_stage_and_resume_gives_the_uninterrupted_run(tmp_path, monkeypatch, capsys):
    """A checkpoint between batches within a stage (--checkpoint-seconds 0: after
    every update), so Ctrl-C in a long stage (the recipe is one of 10,000 episodes) loses at most
    a batch. One stage of 12 episodes in batches of 3, each played in lockstep: Ctrl-C during
    its third update leaves a checkpoint of the first 6 episodes, and --resume gives the run
    that was never interrupted, byte for byte."""
    base = dict(BATCHES, phase1=False, cycles=1, episodes_per_cycle=12, checkpoint_seconds=0.0)
    reference, cfg = smoke(tmp_path / "a", **base), smoke(tmp_path / "b", **base)
    train.train(reference)
    assert train_interrupted(monkeypatch, cfg, 3).code == 130
    assert capsys.readouterr().err.strip().splitlines() == [
        f"interrupted: {cfg.out}/checkpoint.pt holds the first 6 episodes; continue with --resume {cfg.out}"]
    progress = load(cfg.out)["progress"]
    assert (progress["stage"], progress["stage_episodes"], progress["episode"], progress["updates"]) == (0, 6, 6, 2)
    assert len(rows(cfg.out)) == 9 and len(updates(cfg.out)) == 2      # the third batch was logged
    train.train(train.parse_args(["--resume", cfg.out])[0], resume=True)
    assert_same_run(reference.out, cfg.out)


@pytest.mark.slow
def test_phase1_resumed_mid_stage_keeps_the_successes_its_criterion_reads(tmp_path, monkeypatch):
    """Phase 1's window spans the checkpoint: with successes 0, 1, 1 | 1, 0, ... (episode by
    episode; '|' is the checkpoint after the first batch of 3) a window of 3 at target 1 is
    reached at episode 4, only if episodes 2 and 3 still count after --resume."""
    script = {1: 0, 2: 1, 3: 1, 4: 1}
    play = train.Trainer.play

    def scripted_play(self, phase, episodes, *args, **kwargs):
        return [{**result, "stats": {**result["stats"], "success": script.get(n, 0)}}
                for n, result in zip(episodes, play(self, phase, episodes, *args, **kwargs))]
    monkeypatch.setattr(train.Trainer, "play", scripted_play)
    base = dict(phase1_window=3, phase1_target=1.0, phase1_max_episodes=12, episodes_per_update=3, cycles=1,
                checkpoint_seconds=0.0)
    reference, cfg = smoke(tmp_path / "a", **base), smoke(tmp_path / "b", **base)
    train.train(reference)
    assert [r["phase"] for r in rows(reference.out)] == ["phase1"] * 4 + ["phase2"] * 4
    train_interrupted(monkeypatch, cfg, 2)
    assert load(cfg.out)["progress"]["successes"] == [0, 1, 1]
    train.train(train.parse_args(["--resume", cfg.out])[0], resume=True)
    assert_same_run(reference.out, cfg.out)


@pytest.mark.slow
def test_resume_of_a_checkpoint_from_before_the_per_episode_streams_is_one_error_line(smoke_run, tmp_path, capsys):
    """A run folder written before each episode had its own random streams (its progress has no position within a stage, its
    RNG states are the old global ones) cannot go on with the same numbers: one error line
    (exit 2, the one error style of cli.entry_point), and the folder is left as it was."""
    state = load(smoke_run[0])
    del state["progress"]["stage_episodes"]
    out = tmp_path / "old"
    out.mkdir()
    torch.save(state, out / "checkpoint.pt")
    with pytest.raises(SystemExit) as exit_info:
        train.main(["--resume", str(out)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.fullmatch(r"error: .*checkpoint.pt was written before each episode had its own "
                                          r"random streams: it cannot be resumed, train it again", err[0])
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt"]


@pytest.mark.slow
def test_ctrl_c_from_a_shell_stops_the_run_cleanly_and_resume_finishes_it(tmp_path):
    """`python train.py` (one process, a batch's episodes in lockstep), and Ctrl-C (SIGINT to the
    whole process group, as a terminal sends it) after its second update: exit 130 with one line
    and no traceback, nothing of its process group left running, and --resume finishes the run
    the uninterrupted one trains."""
    flags = ["--preset", "smoke", "--no-phase1", "--cycles", "1", "--episodes-per-cycle", "48",
             "--episodes-per-update", "4", "--checkpoint-seconds", "0"]
    out = tmp_path / "b"
    proc = subprocess.Popen([sys.executable, "train.py", *flags, "--out", str(out)], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=like_a_terminal)
    while not (out / "updates.jsonl").exists() or len(updates(out)) < 2:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    returncode, err = proc.wait(timeout=60), proc.stderr.read()
    assert returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith(f"interrupted: {out}/checkpoint.pt")
    for _ in range(100):            # the group is empty once every process in it has exited
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        raise AssertionError("a process of the run's group outlived it")
    assert load(out)["progress"]["episode"] < 48
    train.train(train.parse_args(["--resume", str(out)])[0], resume=True)
    reference = smoke(tmp_path / "a", phase1=False, cycles=1, episodes_per_cycle=48, episodes_per_update=4,
                      checkpoint_seconds=0.0)
    train.train(reference)
    assert_same_run(reference.out, out)


ROW = {"episode": 1, "phase": "phase1", "cycle": -1, "scenario": "s01-r0", "success": 1, "collision": 0,
       "reward": -5.0, "master_reward": -5.0, "travel_time": 1.0, "steps": 1}


def test_resume_cuts_episodes_csv_back_to_the_checkpoint_without_changing_its_bytes(tmp_path):
    """On resume, RunLog keeps the header and the first `episodes` rows exactly as written, so
    a resumed episodes.csv can equal an uninterrupted one byte for byte."""
    log = train.RunLog(str(tmp_path))
    for n in range(1, 4):
        log.episode({**ROW, "episode": n})
    log.close()
    written = (tmp_path / "episodes.csv").read_bytes()
    train.RunLog(str(tmp_path), episodes=2, updates=0).close()
    header_and_two_rows = b"".join(written.splitlines(keepends=True)[:3])
    assert (tmp_path / "episodes.csv").read_bytes() == header_and_two_rows


# --- bad input: one line, non-zero exit, no traceback ------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("argv, message", [
    (["--no-such-flag"], "unrecognized arguments: --no-such-flag"),
    (["--proto-dim", "0"], "--proto-dim must be >= 1"),
    (["--proto-dim", "four"], "argument --proto-dim: invalid int value: 'four'"),
    (["--learners", "0"], "--learners must be in [1, 5], got 0"),
    (["--learners", "6"], "--learners must be in [1, 5], got 6"),          # N_max = 5 (§3.7.1)
    (["--episodes-per-cycle", "0"], "--episodes-per-cycle must be >= 1"),
    (["--lockstep", "0"], "--lockstep must be >= 1, got 0"),
    (["--checkpoint-seconds", "nan"], "--checkpoint-seconds must be a finite number, got nan"),
    (["--resume", "MISSING"], "--resume: no checkpoint at"),
    (["--resume", "MISSING", "--cycles", "5"], "--resume continues a run with its own config"),
])
def test_bad_train_arguments_exit_nonzero_with_one_error_line(argv, message, tmp_path, capsys):
    """A bad value gives a one-line error and a non-zero exit, never a traceback. Nothing is
    trained or written."""
    argv = [str(tmp_path / "missing") if a == "MISSING" else a for a in argv]
    with pytest.raises(SystemExit) as exit_:
        train.main(argv if "--resume" in argv else argv + ["--out", str(tmp_path / "run")])
    assert exit_.value.code not in (0, None)
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if "error:" in line]
    assert len(errors) == 1 and message in errors[0], captured.err
    assert captured.out == "" and not (tmp_path / "run").exists()


@pytest.mark.slow
def test_train_script_with_9_learners_exits_2_with_one_error_line_and_no_traceback():
    """The same from a shell: `python train.py --learners 9` (N_max = 5, §3.7.1)."""
    proc = subprocess.run([sys.executable, "train.py", "--learners", "9"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr == "error: --learners must be in [1, 5], got 9\n"     # the whole of it: one line
    assert proc.stdout == ""


@pytest.mark.slow
def test_resume_from_a_file_that_is_not_a_checkpoint_gives_one_error_line(tmp_path):
    """`python train.py --resume DIR` on a folder whose checkpoint.pt is garbage (not a torch zip
    file) is one error line like a missing one, not an UnpicklingError traceback."""
    (tmp_path / "checkpoint.pt").write_text("garbage\n")
    proc = run_script("--resume", str(tmp_path))
    assert proc.returncode == 2 and proc.stdout == "" and "Traceback" not in proc.stderr
    assert proc.stderr == (
        f"error: --resume: {tmp_path / 'checkpoint.pt'} is not a usable MAPS checkpoint: UnpicklingError\n")


@pytest.mark.slow
def test_force_overwrites_a_finished_run_and_an_overwrite_cut_short_is_visibly_unfinished(smoke_run, tmp_path,
                                                                                          monkeypatch, capsys):
    """A finished run is refused without --force (tests/test_cli.py); with it,
    summary.json and the old run's other files go before anything is written. Ctrl-C during the
    overwrite leaves a folder with no summary.json, which `research.experiments --no-train` does not
    report (it says there is no finished run); the overwrite run to its end is the run itself."""
    from research import experiments
    src, _ = smoke_run
    out = tmp_path / "recipe-seed42"
    shutil.copytree(src, out)
    (out / "evaluation.json").write_text("{}")          # research.experiments' cache of the old run's evaluation
    with pytest.raises(SystemExit, match="already holds a finished run"):
        train.train(smoke(out))
    monkeypatch.setattr(train, "run_episodes", lambda *args: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(SystemExit) as exit_:
        train.main(["--preset", "smoke", "--out", str(out), "--force"])
    monkeypatch.undo()
    assert exit_.value.code == 130
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt", "config.json", "episodes.csv", "updates.jsonl"]
    with pytest.raises(SystemExit, match="no finished runs of recipe under"):
        experiments.run_variants(["recipe"], [42], 1, str(tmp_path), train=False)
    capsys.readouterr()
    assert train.main(["--preset", "smoke", "--out", str(out), "--force", "--json"]) == 0
    assert (out / "episodes.csv").read_bytes() == (src / "episodes.csv").read_bytes()
    assert json.loads((out / "config.json").read_text())["force"] is True


def test_a_loss_that_is_not_finite_stops_the_run_with_one_line(tmp_path, capsys):
    """A value-loss weight of 1e308 (finite, in range) makes the first PPO loss
    infinite. ppo_update stops before the weights take it in: one error line, exit status 2, the
    checkpoint written at the start kept (finite), no summary.json."""
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_:
        train.main(["--preset", "smoke", "--vf-coef", "1e308", "--out", str(out)])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err == (f"error: the PPO loss is inf (epoch 1, minibatch at 0): the run stopped; "
                                             f"{out}/checkpoint.pt holds its last checkpoint\n")
    assert not (out / "summary.json").exists()
    assert all(torch.isfinite(v).all() for v in load(out)["master"].values())


# --- the investigation's switches (all off by default) -----------------------------------
def test_reward_scale_divides_by_the_running_std_of_the_discounted_return_and_clips():
    """RewardScale (SB3 VecNormalize's reward normalization): returns accumulate as
    G_t = gamma G_{t-1} + r_t per trajectory (discounted_returns); rewards are divided by the std
    of the G seen before the last update, and clipped to +-10. Disabled, it passes rewards through."""
    assert train.RewardScale(0.5, enabled=False)(-300.0) == -300.0
    scale = train.RewardScale(0.5, enabled=True)
    np.testing.assert_allclose(scale(np.array([4.0, 2.0])), np.array([4.0, 2.0]) / (1.0 + 1e-8) ** 0.5)  # var 1
    seen = [*train.discounted_returns(np.array([4.0, 2.0]), 0.5), *train.discounted_returns(np.array([0.0]), 0.5)]
    assert seen == [4.0, 4.0, 0.0]                      # G: 4, then 0.5 * 4 + 2 = 4; another trajectory: 0
    scale.update(seen)                                  # G seen: 4, 4, 0 -> var 32/9
    assert scale.stats.var.item() == pytest.approx(32 / 9, rel=1e-3)
    assert scale(3.0) == pytest.approx(3.0 / (32 / 9) ** 0.5, rel=1e-3)
    assert scale(-300.0) == -10.0


@pytest.mark.slow
def test_no_master_feeds_the_workers_zero_and_never_trains_the_master(tmp_path, monkeypatch):
    """The no-Master control: every Worker state ends in z = 0, no update touches the Master, and
    its weights stay as they were initialized."""
    cfg, _, _ = train.parse_args(["--preset", "smoke", "--no-master", "--out", str(tmp_path / "a")])
    assert cfg.master is False           # "--no-master" must not read as the negation of a "no_master"
    trainer = train.Trainer(dataclasses.replace(cfg, out=str(tmp_path / "t")))     # the run's initial networks
    before = {k: v.clone() for k, v in trainer.master.state_dict().items()}
    buffers = {"master": None, "workers": [train.RolloutBuffer(0.99, 0.95) for _ in range(3)]}
    train.run_episodes(trainer.lockstep_env(trainer.envs["phase2"], 1), trainer.master, trainer.worker, [buffers],
                      [train.episode_streams(42, 1)], use_master=False)
    batch = train.concat_batches([b.get() for b in buffers["workers"] if len(b)])
    assert torch.all(batch["obs"][:, 4:] == 0)
    calls = spy_on_updates(monkeypatch)
    train.train(cfg)
    assert calls and not any(learn_master for (_, _, learn_master, _), _, _ in calls)
    assert_same(load(cfg.out)["master"], before, "master")
    assert all("master/entropy" not in u for u in updates(cfg.out))


@pytest.mark.slow
def test_joint_schedule_updates_both_modules_in_every_cycle(tmp_path, monkeypatch):
    """--schedule joint: every cycle is like Algorithm 1's cycle 0."""
    calls = spy_on_updates(monkeypatch)
    train.train(smoke(tmp_path, schedule="joint"))
    assert stages(calls) == [
        ("phase1", -1, True, True), ("phase2", 0, True, True), ("phase2", 1, True, True), ("phase2", 2, True, True)]


def normalization_statistics(t):
    """Copies of every running statistic: the Master's and the Worker's observation RunningNorm
    and the two RewardScales' return statistics, as {name: (mean, var, count)}."""
    norms = {"master": t.master.obs_norm, "worker": t.worker.obs_norm, "reward/master": t.reward_scale[
        "master"].stats, "reward/workers": t.reward_scale["workers"].stats}
    return {k: tuple(b.clone() for b in (n.mean, n.var, n.count)) for k, n in norms.items()}


@pytest.mark.slow
def test_normalization_statistics_change_only_at_updates_and_travel_in_the_checkpoint(tmp_path, monkeypatch):
    """--obs-norm / --reward-norm: the running statistics stay frozen while a batch is collected
    (every episode sees the same ones, so a batch is acted on and learned from with the same
    statistics) and take in exactly that batch at its PPO update: the observation counts grow by
    its number of steps, the reward counts by its number of discounted returns, and only for the
    module that learned (cycle 1: not the Master's, cycle 2: not the Workers'). The last
    statistics are saved with the networks."""
    cfg = smoke(tmp_path / "a", obs_norm=True, reward_norm=True)
    trainer, episodes = {}, []
    real_init, run_episode = train.Trainer.__init__, train.run_episodes

    def remembering_init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        trainer["t"] = self

    def watched_episode(venv, master, worker, buffers, *args, **kwargs):   # a batch's episodes at once
        before = normalization_statistics(trainer["t"])
        result = run_episode(venv, master, worker, buffers, *args, **kwargs)
        episodes.extend([(before, normalization_statistics(trainer["t"]))] * len(buffers))
        return result

    steps, learning = [], []
    calls, update, ppo_update = [], train.Trainer.update, train.ppo_update

    def watched_update(t, episodes, phase, cycle):
        steps.append(tuple(0 if episodes[0][m] is None else sum(len(e[m]["obs"]) for e in episodes)
                           for m in ("master", "workers")))
        before = normalization_statistics(t)
        update(t, episodes, phase, cycle)
        calls.append((cycle, before, normalization_statistics(t)))

    def watched_ppo_update(model, *args, **kwargs):
        keys = ["master", "reward/master"] if model is trainer["t"].master else ["worker", "reward/workers"]
        learning.append((len(calls), keys, normalization_statistics(trainer["t"])))
        return ppo_update(model, *args, **kwargs)
    monkeypatch.setattr(train.Trainer, "__init__", remembering_init)
    monkeypatch.setattr(train, "run_episodes", watched_episode)
    monkeypatch.setattr(train.Trainer, "update", watched_update)
    monkeypatch.setattr(train, "ppo_update", watched_ppo_update)
    train.train(cfg)

    assert len(episodes) == len(rows(cfg.out))
    for before, after in episodes:                    # frozen during collection
        assert_same(before, after, "statistics during an episode")
    assert len(learning) == sum((m > 0) + (w > 0) for m, w in steps)
    for n, keys, during in learning:                  # each module learns with the statistics it acted with
        assert_same({k: during[k] for k in keys}, {k: calls[n][1][k] for k in keys}, "statistics during PPO")
    assert len(calls) == len(updates(cfg.out)) == 8
    for (cycle, before, after), (master_steps, worker_steps) in zip(calls, steps):
        grown = {k: after[k][2].item() - before[k][2].item() for k in after}
        assert grown == pytest.approx({"master": master_steps, "reward/master": master_steps,
                                       "worker": worker_steps, "reward/workers": worker_steps}, abs=1e-3), cycle
        assert (master_steps > 0) == (cycle != 1) and (worker_steps > 0) == (cycle != 2)
        for k in after:                               # a statistic that took in steps has moved
            assert torch.equal(before[k][0], after[k][0]) == (grown[k] < 0.5), (cycle, k)
    state, last = load(cfg.out), calls[-1][2]
    assert torch.equal(state["master"]["obs_norm.mean"], last["master"][0])
    assert torch.equal(state["worker"]["obs_norm.var"], last["worker"][1])
    assert torch.equal(state["reward_scale"]["workers"]["count"], last["reward/workers"][2])


@pytest.mark.slow
def test_the_cli_starts_from_the_default_and_preset_paper_is_configs_defaults(tmp_path, monkeypatch, capsys):
    """`python train.py` runs the default: the recipe (docs/investigation.md) with minibatches of
    1,024, 55,000 episodes and each batch played ahead on two cores (docs/default.md); `--preset
    recipe` is the studies' recipe; `--preset paper` is the paper's configuration, which is
    Config's defaults. Parsing reads only the command line: it gives the
    same config in a folder whose runs/seed42 holds a finished run (the README's first command
    writes one), and only main, the run itself, refuses that folder."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "seed42").mkdir(parents=True)
    (tmp_path / "runs" / "seed42" / "summary.json").write_text("{}")
    cfg, _, _ = train.parse_args([])
    assert cfg == train.Config(**train.PRESETS["default"])
    assert cfg.log_std_init == -1.6 and cfg.obs_norm and cfg.reward_norm and not cfg.phase1
    assert cfg.schedule == "joint" and cfg.episodes_per_cycle == 55000 and cfg.batch_size == 1024
    assert cfg.play_ahead and cfg.cores == 2
    recipe, _, _ = train.parse_args(["--preset", "recipe"])
    assert recipe == dataclasses.replace(cfg, batch_size=2048, episodes_per_cycle=10000, play_ahead=False, cores=1)
    paper, _, _ = train.parse_args(["--preset", "paper"])
    assert paper == train.Config() and paper.learning_rate == 0.005 and paper.phase1
    with pytest.raises(SystemExit) as exit_:
        train.main([])
    assert exit_.value.code == 2 and capsys.readouterr() == (
        "", "error: --out runs/seed42 already holds a finished run (--force overwrites it)\n")
    assert os.listdir(tmp_path / "runs" / "seed42") == ["summary.json"]


# --- what `python train.py` prints ----------------------------------------------------------------
@pytest.mark.slow
def test_a_run_ends_with_a_human_summary_and_the_evaluate_command_to_run_next(tmp_path):
    """Without --json, stdout is for people: a line when it starts, naming the schedule it runs
    (Phase 1, then Algorithm 1's cycles), then the episodes, the wall time, the training success rate, the run folder and the exact evaluate.py command (quoted:
    this folder has a space in its name), which runs. The config is in config.json, not stdout."""
    out = tmp_path / "my run"
    proc = run_script("--preset", "smoke", "--cycles", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "{" not in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads((out / "config.json").read_text())["out"] == str(out)
    eps = rows(out)
    phase2 = [int(r["success"]) for r in eps if r["phase"] == "phase2"]
    assert proc.stdout.splitlines() == [
        f"training {out}: Phase 1 (1 learner, up to 4 episodes), then 1 cycle of Algorithm 1 (0: joint, odd: "
        "Workers, even: Master) of 4 episodes, 3 learners (every setting is in its config.json)",
        f"trained {len(eps)} episodes (Phase 1: {len(eps) - len(phase2)}) in {summary['wall_seconds']:.0f} s",
        f"training success rate over the last {len(phase2)} episodes: {np.mean(phase2):.1%}",
        f"run folder: {out}",
        f"next: python evaluate.py '{out}'"]
    command = shlex.split(proc.stdout.splitlines()[-1].removeprefix("next: "))
    assert command[:2] == ["python", "evaluate.py"]
    evaluation = subprocess.run([sys.executable, *command[1:], "--episodes", "1"], cwd=REPO,
                                capture_output=True, text=True, timeout=300)
    assert evaluation.returncode == 0 and evaluation.stderr == "", evaluation.stderr
    assert "MAPS (my run, z trained)" in evaluation.stdout


def test_the_summarys_success_rate_is_over_the_last_500_training_episodes(tmp_path):
    """100 failures, then 500 successes in Phase 2 (and a Phase 1 that does not count): 100%, not
    the 83% of all 600."""
    log = train.RunLog(str(tmp_path))
    for n in range(1, 611):
        phase = "phase1" if n <= 10 else "phase2"
        log.episode({**ROW, "episode": n, "phase": phase, "cycle": 0, "success": int(n > 110)})
    log.close()
    summary = {"phase1_episodes": 10, "train_episodes": 600, "wall_seconds": 12.3}
    lines = train.report(smoke(tmp_path), summary).splitlines()
    assert lines[:2] == ["trained 610 episodes (Phase 1: 10) in 12 s",
                         "training success rate over the last 500 episodes: 100.0%"]


@pytest.mark.slow
def test_json_prints_the_config_and_the_summary_as_two_json_lines(tmp_path):
    """--json keeps stdout for scripts: config.json's content, then summary.json's, one line each."""
    proc = run_script("--preset", "smoke", "--cycles", "1", "--out", str(tmp_path), "--json")
    assert proc.returncode == 0, proc.stderr
    config, summary = map(json.loads, proc.stdout.splitlines())
    assert config == json.loads((tmp_path / "config.json").read_text())
    assert summary == json.loads((tmp_path / "summary.json").read_text())


def help_of(flag, argv, capsys):
    """The --help entry of `flag`, whitespace collapsed."""
    with pytest.raises(SystemExit) as exit_:
        train.main([*argv, "--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split()).split("options:")[1]     # after the usage lines
    assert "default: None" not in text
    return re.search(rf" {flag} (.*?)(?= --[a-z]|$)", text).group(1)


@pytest.mark.slow
@pytest.mark.parametrize("argv, learning_rate, obs_norm", [
    ([], "0.001", "True"),                         # the default preset (the recipe's step)
    (["--preset", "paper"], "0.005", "False"),     # App. A
    (["--preset=prototype"], "0.0003", "True"),
])
def test_help_shows_the_value_the_chosen_preset_would_run_with(argv, learning_rate, obs_norm, capsys):
    assert help_of("--learning-rate", argv, capsys).endswith(f"(default: {learning_rate})")
    assert help_of("--obs-norm, --no-obs-norm", argv, capsys).endswith(f"(default: {obs_norm})")
