"""Tests for research/train.py: the research switches over train.py's Algorithm 1 (the
investigation's options, the levers, the diagnostics and the imitation; docs/levers.md). Each is off
by default, and a run with none is train.py's run (tests/test_train.py)."""
import dataclasses
import json

import numpy as np
import pytest
import torch

import env as E
import evaluate
import scenarios as S
import train as T
from conftest import assert_same
from ppo import RolloutBuffer
from research import train as R
from research.sampler import PrioritizedSampler
from test_train import REPO, SMOKE, assert_same_run, load, rows, spy_on_updates, train_interrupted, updates
from tools import generator as G
from tools.coordination import run_episode
from tools.rule import rule_policy


def smoke(out, **overrides):
    return R.Config(**{**SMOKE, **overrides}, out=str(out))


def make_trainer(cfg):
    """A research Trainer of cfg's settings, in a run folder of its own beside cfg.out (a Trainer
    writes its run folder, and cfg.out stays free for the run a test trains)."""
    return R.Trainer(dataclasses.replace(cfg, out=f"{cfg.out}-trainer"))


@pytest.fixture(scope="module")
def core_run(tmp_path_factory):
    """A finished smoke run of train.py (seed 42), the start of --init-from."""
    out = tmp_path_factory.mktemp("core")
    T.train(T.Config(**SMOKE, out=str(out)))
    return out


@pytest.mark.slow
def test_with_no_switch_a_research_run_is_train_pys_run(core_run, tmp_path):
    """Every research switch is off by default: the same seed gives train.py's episodes, updates
    and networks bit for bit (only config.json names more settings)."""
    R.train(smoke(tmp_path))
    assert_same_run(core_run, tmp_path)


@pytest.mark.parametrize("argv, message", [
    (["--differentiable-proto", "--no-master"], "--differentiable-proto trains the Master: drop --no-master"),
    (["--imitate-episodes", "0"], "--imitate-episodes must be >= 1, got 0"),
])
def test_bad_research_arguments_exit_nonzero_with_one_error_line(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        R.main(["--preset", "smoke", *argv, "--out", str(tmp_path / "run")])
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert exit_.value.code == 2 and len(errors) == 1 and message in errors[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_train_py_refuses_research_flags_and_resumes_only_its_own_runs(tmp_path, capsys):
    """train.py has the paper's and the recipe's settings only: a research flag is unknown to it,
    and a research run is resumed by research.train, which says so in one line."""
    with pytest.raises(SystemExit):
        T.main(["--preset", "smoke", "--central-value", "--out", str(tmp_path / "a")])
    assert "unrecognized arguments: --central-value" in capsys.readouterr().err
    R.train(smoke(tmp_path / "b", cycles=1, central_value=True))
    with pytest.raises(SystemExit):
        T.main(["--resume", str(tmp_path / "b")])
    assert capsys.readouterr().err.strip() == (f"error: --resume: {tmp_path / 'b'} was trained with research settings: "
                                               f"continue it with python -m research.train --resume {tmp_path / 'b'}")


@pytest.mark.slow
def test_init_from_starts_from_another_runs_networks(core_run, tmp_path):
    """--init-from (demonstrations followed by RL, ours): the new run's networks start as the
    given run's final ones, except the Master's exploration, which restarts at --log-std-init; a
    run whose networks do not fit is one error line."""
    src = core_run
    player = make_trainer(smoke(tmp_path / "b", init_from=str(src), log_std_init=-1.6))
    master = player.master.state_dict()
    assert torch.equal(master.pop("log_std"), torch.full((4,), -1.6))
    assert_same(master, {k: v for k, v in load(src)["master"].items() if k != "log_std"}, "master")
    assert_same(player.worker.state_dict(), load(src)["worker"], "worker")
    with pytest.raises(SystemExit, match="do not fit"):
        make_trainer(smoke(tmp_path / "c", init_from=str(src), obs_norm=True))


@pytest.mark.slow
def test_master_ent_coef_sets_the_masters_entropy_bonus_alone(tmp_path):
    """--master-ent-coef (ours): a large entropy bonus on the Master's Gaussian widens it (log-std
    rises), while the Workers' updates are the same as without it."""
    def after_phase1(master_ent_coef):
        cfg = smoke(tmp_path / str(master_ent_coef), master_ent_coef=master_ent_coef, cycles=1)
        R.train(cfg)
        state = load(cfg.out)
        return state["master"]["log_std"].mean().item(), updates(cfg.out)[0]["worker/policy_loss"]
    (std_0, worker_0), (std_10, worker_10) = after_phase1(0.0), after_phase1(10.0)
    assert std_10 > std_0
    assert worker_0 == worker_10    # the first update: identical data, identical Worker loss


@pytest.mark.slow
def test_fixed_master_std_keeps_the_log_std_at_its_start_while_the_masters_mean_learns(tmp_path):
    """--fixed-master-std (ours): under an entropy bonus that widens the Gaussian (the test above),
    the log-std stays exactly at --log-std-init, and the Master's mean network still trains."""
    cfg = smoke(tmp_path / "fixed", master_ent_coef=10.0, cycles=1, log_std_init=-1.6, fixed_master_std=True)
    start = make_trainer(cfg).master.state_dict()
    R.train(cfg)
    state = load(cfg.out)
    assert torch.equal(state["master"]["log_std"], torch.full_like(start["log_std"], -1.6))
    weights = [k for k in start if k.startswith("policy_net") and k.endswith("weight")]
    assert weights and all(not torch.equal(state["master"][k], start[k]) for k in weights)




def test_team_reward_pays_every_active_worker_the_masters_reward(tmp_path):
    """--worker-reward team: each stored Worker reward is the Master's Eq. 8 reward of that step
    (the min over active learners), so all learners active at a step get the same number."""
    cfg, _, _ = R.parse_args(["--preset", "smoke", "--worker-reward", "team", "--out", str(tmp_path / "a")])
    player = make_trainer(cfg)
    buffers = {"master": T.RolloutBuffer(0.99, 0.95), "workers": [T.RolloutBuffer(0.99, 0.95) for _ in range(3)]}
    venv = player.lockstep_env(player.envs["phase2"], 1)
    T.run_episodes(venv, player.master, player.worker, [buffers], [T.episode_streams(42, 1)])
    master_rewards = buffers["master"].rewards
    for b in buffers["workers"]:
        assert b.rewards == master_rewards[:len(b.rewards)]   # a learner's steps are the episode's first ones




# --- training on generated configurations, and the imitation's teacher ------------------
def train_configurations(path, names):
    """A scenario file of the named configurations of splits/train.json, in that order."""
    split = {s["name"]: s for s in json.loads((REPO / "splits" / "train.json").read_text())}
    path.write_text(json.dumps([split[n] for n in names]))
    return str(path)


@pytest.mark.slow
def test_the_teacher_switch_decides_who_drives_and_labels_the_imitation(tmp_path):
    """--scenarios trains on the file's configurations alone; --teacher picks the policy that
    --imitate copies. On g0-000010 of splits/train.json the rule policy collides and the planner
    crosses all three learners (in 5, 6, 3 steps); the first IMITATE_ROUND episodes are the
    teacher's own, so 2 imitation episodes show which teacher drove them."""
    path = train_configurations(tmp_path / "one.json", ["g0-000010"])
    outcomes = {}
    for teacher in ("rule", "planner", "planner-margin"):
        out = tmp_path / teacher
        R.train(smoke(out, imitate=True, imitate_episodes=2, teacher=teacher, scenarios=path))
        outcomes[teacher] = [(r["scenario"], r["success"], r["collision"], r["travel_time"]) for r in rows(out)]
    assert [o[:3] for o in outcomes["rule"]] == [("g0-000010", "0", "1")] * 2
    assert outcomes["planner"] == [("g0-000010", "1", "0", "4.66667")] * 2          # (5 + 6 + 3) / 3
    assert [o[:3] for o in outcomes["planner-margin"]] == [("g0-000010", "1", "0")] * 2   # crosses too, with its gap
    assert updates(tmp_path / "planner")[0]["imitate/samples"] == 2 * (5 + 6 + 3)    # a label per learner-step


@pytest.mark.slow
def test_the_imitation_plays_the_same_episodes_and_labels_one_at_a_time_or_in_lockstep(tmp_path):
    """--imitate's teacher round at --lockstep 1 and 4 (a batch of 4, rows ending apart, then one
    of 2): the same episodes.csv and the same fit, byte for byte. They are highway-env's episodes:
    the configurations env.IntersectionEnv draws after reset(seed=seed + 1), each played by the
    rule policy to the same end, and a label per learner-step (the learners' travel times)."""
    for lockstep in (1, 4):
        R.train(smoke(tmp_path / str(lockstep), imitate=True, imitate_episodes=6, lockstep=lockstep))
    assert (tmp_path / "1" / "episodes.csv").read_bytes() == (tmp_path / "4" / "episodes.csv").read_bytes()
    assert (tmp_path / "1" / "updates.jsonl").read_bytes() == (tmp_path / "4" / "updates.jsonl").read_bytes()
    env = E.IntersectionEnv(S.configurations(), 3)
    env.reset(seed=R.Config(**SMOKE).seed + 1)
    labels = 0
    for row in rows(tmp_path / "1"):
        env.reset()
        info = run_episode(env, rule_policy, env.scenario)
        assert (row["scenario"], row["success"], row["collision"], row["steps"]) == \
               (info["scenario"], str(int(info["success"])), str(int(info["collision"])), str(info["steps"]))
        labels += info["travel_time"].sum()
    assert updates(tmp_path / "1")[0]["imitate/samples"] == labels


@pytest.mark.slow
@pytest.mark.parametrize("what", ["the file", "a renamed copy of one of its configurations",
                                  "a mirrored, rotated, reordered copy of one of its configurations"])
def test_the_test_split_is_never_trained_on(what, tmp_path, capsys):
    """--scenarios refuses splits/test.json itself, and any file that shares a configuration with
    it (the same vehicles under another name, or its mirror image turned by a quarter with its
    learners listed in reverse, among training configurations): one error line, exit 2, nothing
    written."""
    if what == "the file":
        path = str(REPO / "splits" / "test.json")
        message = f"--scenarios {path}: is the test split"
    else:
        test = json.loads((REPO / "splits" / "test.json").read_text())[5]
        if what.startswith("a mirrored"):
            mirror = {"E": "W", "W": "E", "left": "right", "right": "left"}     # east-west, and the turns
            vehicles = [{**v, "approach": {"N": "E", "E": "S", "S": "W", "W": "N"}[mirror.get(v["approach"], v["approach"])],
                         "turn": mirror.get(v["turn"], v["turn"])} for v in test["vehicles"]]
            learners = [v for v in vehicles if v["learner"]]
            test = {**test, "vehicles": learners[::-1] + [v for v in vehicles if not v["learner"]]}
        path = tmp_path / "mixed.json"
        train_configurations(path, ["g0-000004", "g0-000010"])
        path.write_text(json.dumps(json.loads(path.read_text()) + [{**test, "name": "mine"}]))
        path, message = str(path), f"--scenarios {path}: shares 1 configurations with the test split"
    with pytest.raises(SystemExit) as exit_:
        R.main(["--preset", "smoke", "--scenarios", path, "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert exit_.value.code == 2 and len(errors) == 1, err
    assert errors[0].endswith(f"error: {message} (splits/test.json), which is never trained on"), err
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
@pytest.mark.parametrize("argv, message", [
    (["--teacher", "oracle", "--imitate"], "argument --teacher: invalid choice: 'oracle'"),
    (["--teacher", "planner"], "--teacher is the policy --imitate copies: add --imitate"),
    (["--scenarios", "MISSING"], "cannot read scenarios"),
])
def test_bad_teacher_or_scenarios_is_one_error_line(argv, message, tmp_path, capsys):
    argv = [str(tmp_path / "missing.json") if a == "MISSING" else a for a in argv]
    with pytest.raises(SystemExit) as exit_:
        R.main(["--preset", "smoke", *argv, "--out", str(tmp_path / "run")])
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert exit_.value.code == 2 and len(errors) == 1 and message in errors[0]
    assert not (tmp_path / "run").exists()


# --- the levers (docs/levers.md) ---------------------------------------------------------
@pytest.mark.slow
def test_differentiable_proto_moves_the_masters_policy_in_a_workers_only_cycle_and_nothing_else_of_it(
        tmp_path, monkeypatch):
    """Lever a: in cycle 1 of Algorithm 1 (the Workers learn, the Master's own PPO does not) every
    update with --differentiable-proto moves every parameter of the Master's policy net, through
    z, and leaves its value net and log-std bit-identical; without the flag the whole Master
    stays put there (test_frozen_module_keeps_its_weights_master_in_cycle_1_workers_in_cycle_2)."""
    snapshot = lambda t: {n: p.detach().clone() for n, p in t.master.named_parameters()}
    calls = spy_on_updates(monkeypatch, snapshot)
    R.train(smoke(tmp_path, phase1=False, cycles=2, differentiable_proto=True))
    in_cycle_1 = [(before, after) for (_, cycle, _, _), before, after in calls if cycle == 1]
    assert len(in_cycle_1) == 2
    for before, after in in_cycle_1:
        moved = {n for n in before if not torch.equal(before[n], after[n])}
        assert moved == {n for n in before if n.startswith("policy_net")}


@pytest.mark.slow
def test_central_value_rows_carry_s_m_its_statistics_learn_and_the_run_evaluates(tmp_path):
    """Lever b: with --central-value the Workers' rows are [kinematics, z, s^M] (4 + 4 + 20), the
    s^M of the Master's own steps; after a run the checkpoint holds the 28-input value net and
    value statistics that took in the returns, and evaluate.py rebuilds and drives it."""
    cfg = smoke(tmp_path, phase1=False, cycles=1, central_value=True)
    result = make_trainer(cfg).play("phase2", [1], True, True)[0]
    rows, master_obs = result["workers"]["obs"], result["master"]["obs"]
    assert rows.shape[1] == 28
    assert {tuple(r) for r in rows[:, 8:].tolist()} <= {tuple(r) for r in master_obs.tolist()}
    R.train(cfg)
    state = load(tmp_path)
    assert state["worker"]["value_net.0.weight"].shape == (64, 28) and state["worker"]["value_norm.count"] > 1
    _, policy = evaluate.load_policy(str(tmp_path))
    assert evaluate.evaluate(E.IntersectionEnv(S.configurations(), 3), policy, 2, 0)["episodes"] == 2


@pytest.mark.slow
def test_prioritized_scenarios_are_the_samplers_draws_in_episode_order_and_survive_resume(tmp_path, monkeypatch):
    """Lever c: episode n plays the configuration the sampler draws with the third word of
    SeedSequence([seed, n]), from the outcomes of the batches before (replayed here from
    episodes.csv), though a batch's episodes are played together (--lockstep); the checkpoint
    holds the sampler's state. A run interrupted during the third update and resumed gives the
    same run bit for bit."""
    base = dict(phase1=False, cycles=1, episodes_per_cycle=9, episodes_per_update=3, checkpoint_seconds=0.0,
                prioritized_scenarios=True)
    reference, cfg = smoke(tmp_path / "a", **base), smoke(tmp_path / "b", **base)
    R.train(reference)
    names, sampler, eps = [c.name for c in S.configurations()], PrioritizedSampler(72), rows(reference.out)
    for start in range(0, 9, 3):
        for r in eps[start:start + 3]:
            n = int(r["episode"])
            rng = np.random.default_rng(np.random.SeedSequence([42, n]).generate_state(3, np.uint64)[2])
            assert r["scenario"] == names[sampler.draw(rng, n)]
        for r in eps[start:start + 3]:
            sampler.record(names.index(r["scenario"]), int(r["success"]), int(r["episode"]))
    assert load(reference.out)["sampler"] == sampler.state_dict()
    train_interrupted(monkeypatch, cfg, 3, R.train)
    assert load(cfg.out)["progress"]["episode"] == 6
    R.train(R.parse_args(["--resume", cfg.out])[0], resume=True)
    assert_same_run(reference.out, cfg.out)


def test_vary_learners_draws_k_from_1_to_5_per_phase2_episode_and_the_workers_get_k_paths(tmp_path, monkeypatch):
    """Lever f: with --vary-learners each Phase 2 episode draws its k (all of 1..5 within 60
    episodes; Phase 1 keeps its one learner) and is played on the k-learner env: k Worker
    buffers, one path each, besides the Master's. Without the flag every episode is Phase 2's."""
    player = make_trainer(smoke(tmp_path / "k", vary_learners=True))
    ks = [player.job("phase2", n)[0] for n in range(1, 61)]
    assert set(ks) == {1, 2, 3, 4, 5}
    assert {player.job("phase1", n)[0] for n in range(1, 21)} == {"phase1"}
    assert make_trainer(smoke(tmp_path / "plain")).job("phase2", 1) == ("phase2", None)
    buffers = []

    class CountingBuffer(RolloutBuffer):
        def __init__(self, *args):
            super().__init__(*args)
            self.paths = 0
            buffers.append(self)

        def finish_path(self, *args, **kwargs):
            self.paths += 1
            super().finish_path(*args, **kwargs)
    monkeypatch.setattr(T, "RolloutBuffer", CountingBuffer)
    for k in range(1, 6):
        buffers.clear()
        player.play(k, [ks.index(k) + 1], True, True)
        master, workers = buffers[0], buffers[1:]
        assert player.envs[k].n_learners == k and len(workers) == k
        assert master.paths == 1 and [b.paths for b in workers] == [1] * k


# --- diagnostic g: --route-obs ----------------------------------------------------------
@pytest.mark.slow
def test_a_route_obs_run_trains_and_evaluate_py_and_experiments_observe_its_routes(tmp_path, capsys):
    """With --route-obs the run's envs observe 7 features per vehicle, its checkpoint holds a
    35-input Master and an 11-input Worker, and `python evaluate.py RUN` and
    research.experiments.evaluate_conditions build the env with the run's route_obs (a 4-feature env
    would not fit the networks)."""
    from research import experiments
    cfg = smoke(tmp_path, route_obs=True)
    assert make_trainer(cfg).envs["phase2"].observation_space["workers"].shape == (3, 7)
    R.train(cfg)
    state = load(tmp_path)
    assert state["master"]["policy_net.0.weight"].shape == (128, 35)
    assert state["worker"]["policy_net.0.weight"].shape == (64, 11)
    assert evaluate.main([str(tmp_path), "--episodes", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["episodes"] == 2
    results = experiments.evaluate_conditions(str(tmp_path), [("k5", 5, "trained"), ("zero", None, "zero")],
                                              S.configurations(), 2, 0)
    assert [results[k]["learners"] for k in ("k5", "zero")] == [5, 3]


@pytest.mark.slow
def test_route_obs_with_central_value_differentiable_proto_and_obs_norm_trains(tmp_path):
    """--route-obs with levers a and b and --obs-norm: the Workers' rows are [7 features, z, s^M]
    (7 + 4 + 35 = 46), the value net reads all 46, the observation statistics take in 7 columns,
    and a smoke run finishes."""
    cfg = smoke(tmp_path, phase1=False, cycles=2, route_obs=True, central_value=True, differentiable_proto=True,
                obs_norm=True)
    result = make_trainer(cfg).play("phase2", [1], True, True)[0]
    assert result["workers"]["obs"].shape[1] == 46 and result["master"]["obs"].shape[1] == 35
    summary = R.train(cfg)
    assert summary["train_episodes"] == 8
    state = load(tmp_path)
    assert state["worker"]["value_net.0.weight"].shape == (64, 46)
    assert state["worker"]["obs_norm.mean"].shape == (7,) and state["worker"]["obs_norm.count"] > 1


# --- --scenarios fresh: a new configuration every episode ----------------------------------
@pytest.mark.slow
def test_fresh_configurations_are_the_seeds_own_and_pass_the_cheap_filters():
    """Episode n's fresh configuration comes from its own stream of (seed, n): the same seed gives
    the same configurations, in any batch and order; another seed others. Each passes the gap and
    background filters, and is named f<episode>-<draw> after the first draw of its stream that did."""
    episodes = list(range(1, 25))
    first = R.fresh_configurations(42, episodes, set())
    assert R.fresh_configurations(42, episodes[::-1], set())[::-1] == first
    assert R.fresh_configurations(42, episodes[5:9], set()) == first[5:9]
    assert [s.vehicles for s in R.fresh_configurations(43, episodes, set())] != [s.vehicles for s in first]
    assert G.cheap_rejections(first) == [""] * len(first)
    for n, s in zip(episodes, first):
        episode, draw = map(int, s.name[1:].split("-"))
        assert episode == n and s.vehicles == G.draw(R.fresh_stream(42, n), draw).vehicles
        assert all(G.cheap_rejections([G.draw(R.fresh_stream(42, n), d)]) != [""] for d in range(draw))
    assert sum(s.name.endswith("-0") for s in first) < len(first)     # some first draws were refused


@pytest.mark.slow
def test_a_fresh_run_never_plays_a_test_split_configuration_and_ignores_lockstep(tmp_path, monkeypatch):
    """--scenarios fresh refuses any draw that is a configuration of the test split (here a fake
    split holding episode 3's first choice, rotated, mirrored and renamed: it is drawn past), and
    the configurations a run plays, Phase 1's too, are fresh_configurations' whatever --lockstep."""
    alone = R.fresh_configurations(42, [3], set())[0]
    copy = S.rotate(S.Scenario("t", tuple(S.V(G.MIRROR[v.approach], v.distance, G.MIRROR_TURN[v.turn], v.learner)
                                          for v in alone.vehicles)), 1)
    split = tmp_path / "test.json"
    split.write_text(json.dumps([S.to_json(copy)]))
    monkeypatch.setattr(R, "TEST_SPLIT", str(split))
    refused = R.fresh_configurations(42, [3], R.held_out_forms())[0]
    assert G.canonical(refused) != G.canonical(alone) and int(refused.name.split("-")[1]) > int(alone.name.split("-")[1])
    played = {}
    for lockstep in (1, 4):
        out = tmp_path / f"lockstep{lockstep}"
        R.train(smoke(out, scenarios="fresh", lockstep=lockstep, phase1_max_episodes=2, phase1_window=2, cycles=1,
                      episodes_per_cycle=6, episodes_per_update=3))
        played[lockstep] = [(r["episode"], r["phase"], r["scenario"]) for r in rows(out)]
    assert played[1] == played[4]
    assert {phase for _, phase, _ in played[1]} == {"phase1", "phase2"}
    names = [s.name for s in R.fresh_configurations(42, [int(e) for e, _, _ in played[1]], R.held_out_forms())]
    assert [name for _, _, name in played[1]] == names and refused.name in names


@pytest.mark.slow
def test_fresh_with_a_switch_that_needs_a_fixed_set_is_one_error_line(tmp_path, capsys):
    argv, message = ["--prioritized-scenarios"], "--prioritized-scenarios scores a fixed set of configurations: not " \
                                                 "with --scenarios fresh"
    with pytest.raises(SystemExit) as exit_:
        R.main(["--preset", "smoke", "--scenarios", "fresh", *argv, "--out", str(tmp_path / "run")])
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert exit_.value.code == 2 and errors == [f"error: {message}"]
    assert not (tmp_path / "run").exists()


# --- the imitation at scale: fresh configurations, a share of the states labelled, the newest labels kept ---
def test_label_masks_are_each_episodes_own_and_label_about_the_share():
    """Which decisions the teacher labels comes from each episode's own stream: the same masks in
    any batch, about `share` of them set; share 1 labels everything (no mask)."""
    from research.imitate import label_masks
    masks = label_masks(42, range(40), 0.25)
    assert masks.shape == (40, E.MAX_STEPS) and masks.dtype == bool
    assert (label_masks(42, [7, 3], 0.25) == masks[[7, 3]]).all()
    assert 0.15 < masks.mean() < 0.35 and not (label_masks(43, range(40), 0.25) == masks).all()
    assert label_masks(42, range(40), 1.0) is None


def test_the_teacher_labels_only_the_masked_decisions_of_a_learned_round():
    """play_and_label with a learned policy driving: masks all set label what no mask labels,
    masks all clear label nothing, and the episodes are the same either way (the learned policy
    drives, whoever labels)."""
    from research.imitate import TEACHERS, play_and_label
    import vector_env as V
    scenarios = S.configurations()[:4]
    master, worker = T.make_networks(dataclasses.asdict(T.Config(**SMOKE)))
    learned = evaluate.maps_policy(master, worker)
    played = {}
    for name, masks in (("none", None), ("all", np.ones((4, E.MAX_STEPS), bool)),
                        ("clear", np.zeros((4, E.MAX_STEPS), bool))):
        venv = V.VectorIntersectionEnv(scenarios, 3, 4)
        played[name] = play_and_label(venv, scenarios, TEACHERS["rule"], learned, masks)
    for (labels, info), (all_labels, all_info), (clear, clear_info) in zip(played["none"], played["all"],
                                                                            played["clear"]):
        assert labels["label"] == all_labels["label"] and len(labels["label"]) == info["travel_time"].sum()
        assert clear["label"] == [] and info["steps"] == all_info["steps"] == clear_info["steps"]


@pytest.mark.slow
def test_imitation_on_fresh_configurations_plays_them_and_keeps_the_newest_labels(tmp_path):
    """--imitate --scenarios fresh plays episode n's fresh configuration (fresh_configurations,
    episodes numbered from 0), the same at any --lockstep for the teacher's round; with
    --imitate-replay N the fit keeps the newest N labels, and with --imitate-label-share the
    learned rounds are labelled in part."""
    outs = {}
    for lockstep in (1, 4):
        outs[lockstep] = tmp_path / f"lockstep{lockstep}"
        R.train(smoke(outs[lockstep], imitate=True, scenarios="fresh", imitate_episodes=8, imitate_round=4,
                      imitate_replay=30, imitate_label_share=0.5, lockstep=lockstep))
    names = [s.name for s in R.fresh_configurations(R.Config(**SMOKE).seed, range(8), R.held_out_forms())]
    assert [r["scenario"] for r in rows(outs[1])] == [r["scenario"] for r in rows(outs[4])] == names
    assert rows(outs[1])[:4] == rows(outs[4])[:4]          # the teacher's round
    fits = updates(outs[1])
    assert len(fits) == 2 and fits[0]["imitate/samples"] <= 30 and fits[1]["imitate/samples"] == 30


def test_anneal_lr_decays_the_step_size_linearly_towards_zero_over_the_runs_episodes(tmp_path, monkeypatch):
    """--anneal-lr: each update steps with lr * (1 - the episodes played before its batch / the
    run's), here 3 cycles x 4 episodes in batches of 2: lr x 12/12, 10/12, ..., 2/12, for the module
    that learns (cycle 0 both, cycle 1 the Workers, cycle 2 the Master: Algorithm 1), and the last
    step size travels in the checkpoint's optimizers."""
    steps, ppo = [], T.Trainer.ppo

    def spy(self, module, net, optimizer, batch, **settings):
        steps.append((module, optimizer.param_groups[0]["lr"]))
        return ppo(self, module, net, optimizer, batch, **settings)
    monkeypatch.setattr(T.Trainer, "ppo", spy)
    T.train(smoke(tmp_path, phase1=False, anneal_lr=True), make_trainer=R.Trainer)
    learns = {0: ("master", "workers"), 2: ("master", "workers"), 4: ("workers",), 6: ("workers",), 8: ("master",),
              10: ("master",)}
    assert steps == [(module, pytest.approx(0.005 * (12 - e) / 12)) for e, modules in learns.items() for module in modules]
    state = load(tmp_path)
    assert state["master_opt"]["param_groups"][0]["lr"] == state["worker_opt"]["param_groups"][0]["lr"] == steps[-1][1]


def test_the_prioritized_sampler_plays_in_the_learning_process_only():
    with pytest.raises(T.ConfigError, match="--prioritized-scenarios draws in the process that plays"):
        R.Config(prioritized_scenarios=True, play_ahead=True, cores=2)
