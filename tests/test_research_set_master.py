"""Tests for research/set_master.py: the set (attention) Master of MAPS §5.4's suggestion (ours),
its tokens in highway-env and the vector env, and a research run that trains it and evaluate.py's
loader rebuilds."""
import json

import numpy as np
import pytest
import torch
import torch.nn as nn
from torch.distributions import Normal

import env as E
import evaluate
import scenarios as S
import vector_env as V
from conftest import assert_same
from maps import Master
from research import set_master as SM
from research import train as R
from research.networks import LeverMaster, LeverWorker, make_networks
from scenarios import Scenario
from test_env import FIVE
from test_train import load
from test_vector_env import MIXES, random_actions

torch.set_num_threads(1)
F = SM.N_TOKEN_FEATURES


def set_env(*vehicles):
    """A SetEnv over one hand-built scenario, reset (test_env.make_env's, observing tokens)."""
    env = SM.SetEnv([Scenario("hand", tuple(vehicles))], n_learners=sum(v.learner for v in vehicles))
    env.reset(seed=0)
    return env


def master_obs(rows=8, present=(1, 1, 1, 0, 0), seed=0):
    """(rows, 5 * 10) random tokens; the slots marked 0 in `present` are padding (all zeros)."""
    g = torch.Generator().manual_seed(seed)
    tokens = torch.randn(rows, E.N_MAX, F, generator=g)
    tokens[..., SM.PRESENT] = 1.0
    tokens[:, torch.tensor(present) == 0] = 0.0
    return tokens.flatten(1)


def permuted(obs, order):
    """s^M with its vehicles' slots in `order`."""
    return obs.unflatten(-1, (E.N_MAX, F))[..., order, :].flatten(-2)


def test_set_master_layers_and_parameter_count():
    """A 9 -> 64 -> 64 embedding per vehicle (its 10 features less the presence flag), one
    self-attention of 2 heads on 64 features, two pooling queries, heads 64 -> 64 -> d = 4 (tanh)
    and 64 -> 64 -> 1. Parameters, by hand: embedding 9*64+64 + 64*64+64 = 4,800; empty token 64;
    self-attention 4 * (64*64 + 64) = 16,640; LayerNorm 128; two poolings 2 * (64 + 16,640) =
    33,408; policy head 4,160 + 64*4+4 = 4,420; value head 4,160 + 65 = 4,225; log-std 4: 63,689,
    against maps.Master's 137,865 (two 20 -> 128 -> 256 -> 128 MLPs). make_networks builds it for
    --master-arch set, with the paper's Worker (4 + d inputs); the default stays the paper's."""
    master, worker = make_networks({"proto_dim": 4, "master_arch": "set"})
    assert isinstance(master, SM.SetMaster) and isinstance(worker, LeverWorker)
    linears = lambda net: [(m.in_features, m.out_features) for m in net.modules() if type(m) is nn.Linear]
    assert linears(master.embed) == [(9, 64), (64, 64)]
    assert linears(master.policy_head) == [(64, 64), (64, 4)] and isinstance(master.policy_head[-1], nn.Tanh)
    assert linears(master.value_head) == [(64, 64), (64, 1)]
    for attention in (master.attention, master.policy_pool.attention, master.value_pool.attention):
        assert attention.embed_dim == 64 and attention.num_heads == 2
    count = lambda net: sum(p.numel() for p in net.parameters())
    assert count(master) == 63_689 and count(Master()) == 137_865
    assert linears(worker.policy_net)[0] == (8, 64)
    assert type(make_networks({"proto_dim": 4})[0]) is LeverMaster


def test_set_master_keeps_maps_masters_interface():
    """What train.py and evaluate.py call: a single s^M (50,) gives z (d,) and a scalar value;
    act's mean is forward's tanh mean inside (-1, 1), its log-prob the diagonal Gaussian's with
    the learned log-std, and evaluate_actions gives the same log-prob with gradients."""
    master = SM.SetMaster(log_std_init=-1.6)
    obs = master_obs(4)
    assert master(obs[0]).shape == (4,) and master.value(obs[0]).shape == ()
    action, log_prob, value = master.act(obs, generator=torch.Generator().manual_seed(0))
    mean, _, _ = master.act(obs, deterministic=True)
    torch.testing.assert_close(mean, master(obs).detach())
    assert mean.abs().max() < 1
    expected = Normal(mean, torch.full_like(mean, np.exp(-1.6))).log_prob(action).sum(-1)
    torch.testing.assert_close(log_prob, expected)
    again, entropy, value_again = master.evaluate_actions(obs, action)
    torch.testing.assert_close(again.detach(), log_prob)
    assert again.requires_grad and entropy.shape == (4,) and torch.equal(value_again.detach(), value)


@pytest.mark.parametrize("obs_norm", [False, True])
def test_permuting_the_vehicles_leaves_z_and_the_value_unchanged_but_moves_the_concatenated_masters_z(obs_norm):
    """Invariance by construction: the same five vehicles in another slot order give the set
    Master the same z and V_M (to float rounding), with or without the observation statistics
    (one set for every vehicle); the concatenation (maps.Master's architecture on the same
    50 inputs) reads each slot with its own weights, so its z moves."""
    torch.manual_seed(0)
    master, concat = SM.SetMaster(obs_norm=obs_norm), LeverMaster(features=F)
    obs, order = master_obs(present=(1, 1, 1, 1, 1)), [3, 0, 4, 1, 2]
    if obs_norm:
        master.obs_norm.update(obs)
    with torch.no_grad():
        torch.testing.assert_close(master(permuted(obs, order)), master(obs), rtol=0, atol=1e-6)
        torch.testing.assert_close(master.value(permuted(obs, order)), master.value(obs), rtol=0, atol=1e-5)
        assert (concat(permuted(obs, order)) - concat(obs)).abs().max() > 1e-4


def test_an_absent_vehicles_features_change_nothing_whatever_they_hold():
    """The key-padding mask: a slot whose presence flag is 0 is not read, so filling its other
    features with anything (large numbers, NaN) leaves z and V_M bit for bit, in training and in
    evaluation mode, and the observation statistics learn from present vehicles only. With no
    vehicle at all, z and V_M are finite (the empty token is there to attend to)."""
    torch.manual_seed(0)
    master = SM.SetMaster(obs_norm=True)
    obs = master_obs()
    garbage = obs.clone().unflatten(-1, (E.N_MAX, F))
    garbage[:, 3, :SM.PRESENT] = 1e6
    garbage[:, 4, :SM.PRESENT] = float("nan")
    garbage = garbage.flatten(1)
    for mode in (master.train, master.eval):        # eval: torch's fast attention path
        mode()
        with torch.no_grad():
            assert torch.equal(master(garbage), master(obs)) and torch.equal(master.value(garbage), master.value(obs))
    master.obs_norm.update(garbage)
    present = obs.unflatten(-1, (E.N_MAX, F))[:, :3, :E.N_KINEMATICS].reshape(-1, E.N_KINEMATICS)
    torch.testing.assert_close(master.obs_norm.mean, present.mean(0), rtol=0, atol=1e-3)   # after a 1e-4 prior
    empty = torch.zeros(1, E.N_MAX * F)
    assert torch.isfinite(master(empty)).all() and torch.isfinite(master.value(empty)).all()


def test_a_vehicle_at_the_centre_standing_still_is_a_vehicle_not_padding():
    """(0, 0) is the centre of the intersection: a present vehicle there with zero speed (every
    feature 0 but its presence flag) changes z and V_M, against the same slot marked absent."""
    torch.manual_seed(0)
    master = SM.SetMaster()
    absent = master_obs(present=(1, 1, 0, 0, 0))
    at_centre = absent.clone()
    at_centre[:, 2 * F + SM.PRESENT] = 1.0
    with torch.no_grad():
        assert (master(at_centre) - master(absent)).abs().min() > 0
        assert (master.value(at_centre) - master.value(absent)).abs().min() > 0


def test_set_env_slots_carry_presence_learner_flag_and_approach_and_workers_read_their_kinematics():
    """SetEnv on tests/test_env.py's FIVE, slots N20, N50, E40, S30, W10 (Eq. 2's order): each slot
    is the paper env's kinematics, then learner (N50, S30, W10 learn), the approach one-hot and
    presence 1; the Workers' own states are the paper's (k, 4). Three vehicles fill three slots
    and the other two are zeros, presence included (Eq. 3)."""
    env, plain = set_env(*FIVE), E.IntersectionEnv([Scenario("hand", FIVE)], 3)
    plain.reset(seed=0)
    obs, plain_obs = env._observe(), plain._observe()
    assert env.observation_space["master"].shape == (50,) and env.observation_space["workers"].shape == (3, 4)
    slots = obs["master"].reshape(E.N_MAX, F)
    assert np.array_equal(slots[:, :4], plain_obs["master"].reshape(E.N_MAX, 4))
    assert slots[:, 4:].tolist() == [[0, 1, 0, 0, 0, 1], [1, 1, 0, 0, 0, 1], [0, 0, 1, 0, 0, 1],
                                     [1, 0, 0, 1, 0, 1], [1, 0, 0, 0, 1, 1]]
    assert np.array_equal(obs["workers"], plain_obs["workers"])
    three = set_env(*FIVE[:2], FIVE[4])._observe()["master"].reshape(E.N_MAX, F)
    assert three[:3, SM.PRESENT].tolist() == [1, 1, 1] and not three[3:].any()


def test_the_set_envs_step_alike_on_highway_env_and_the_vector_env():
    """SetEnv and SetVectorEnv side by side (vector_env.lockstep with the pair): every state,
    token and reward bit for bit, with 3 and with 5 learners."""
    scenarios = S.configurations()[3::12][:6]
    for k in (3, 5):
        actions = np.concatenate([random_actions(1, k, MIXES["mostly-decelerate"], seed=n) for n in range(6)])
        report = V.lockstep(scenarios, k, actions, envs=SM.ENVS)
        assert report["first"] is None and report["steps_differing"] == 0


# eight vehicles, two on each approach (beyond the paper's five): the first three learn
EIGHT = tuple(S.V(a, d, turn, n < 3) for n, (a, d, turn) in enumerate(
    [("N", 25, "left"), ("E", 40, "straight"), ("S", 55, "straight"), ("W", 10, "right"),
     ("N", 60, "straight"), ("E", 5, "right"), ("S", 15, "left"), ("W", 70, "straight")]))


def test_more_than_five_vehicles_step_bit_identically_and_the_set_envs_token_each():
    """Seven and eight vehicles (3 learners; 5, zero-shot): the vector env and highway-env step
    alike bit for bit, the paper's envs and the set envs. The paper's s^M holds the first N_MAX = 5
    in Eq. 2's order (N, E, S, W, nearest first), 20 numbers; the set envs' holds all eight, and
    their first five slots' kinematics are the paper's."""
    scenarios = [Scenario("eight", EIGHT), Scenario("seven", EIGHT[:7]), *S.configurations()[:2]]
    for k in (3, 5):
        actions = np.concatenate([random_actions(1, k, p, seed=n) for n, p in enumerate([0.2, 0.5, 0.8, 0.5])])
        for envs in ((E.IntersectionEnv, V.VectorIntersectionEnv), SM.ENVS):
            report = V.lockstep(scenarios, k, actions, envs=envs)
            assert report["first"] is None and report["steps_differing"] == 0
    env, plain = set_env(*EIGHT), E.IntersectionEnv([Scenario("hand", EIGHT)], 3)
    plain.reset(seed=0)
    tokens, paper = env._observe()["master"].reshape(8, F), plain._observe()["master"]
    assert env.observation_space["master"].shape == (80,) and paper.shape == (20,)
    assert tokens[:, SM.PRESENT].all() and np.array_equal(tokens[:5, :4].reshape(-1), paper)
    assert [E.APPROACHES[i] for i in tokens[:, 5:9].argmax(1)] == ["N", "N", "E", "E", "S", "S", "W", "W"]


def test_a_set_master_reads_any_number_of_slots():
    """No weight depends on the slots: the same three vehicles in a 5-slot s^M and in an 8-slot one
    (padding between them too) give the same z and V_M, so a Master trained on the 72 reads 8."""
    torch.manual_seed(0)
    master = SM.SetMaster()
    five = master_obs(present=(1, 1, 1, 0, 0))
    eight = torch.zeros(len(five), 8, F)
    eight[:, [0, 4, 7]] = five.unflatten(-1, (E.N_MAX, F))[:, :3]
    with torch.no_grad():
        torch.testing.assert_close(master(eight.flatten(1)), master(five), rtol=0, atol=1e-6)
        torch.testing.assert_close(master.value(eight.flatten(1)), master.value(five), rtol=0, atol=1e-5)


def test_a_set_master_smoke_run_trains_and_evaluates_loader_rebuilds_it(tmp_path):
    """python -m research.train --preset smoke --master-arch set --obs-norm: the run's config
    names the architecture, its checkpoint holds the SetMaster (token statistics that learned),
    evaluate.load_run rebuilds it from the checkpoint alone, parameter for parameter, and its
    policy plays two evaluation episodes on SetEnv."""
    out = tmp_path / "run"
    assert R.main(["--preset", "smoke", "--master-arch", "set", "--obs-norm", "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["master_arch"] == "set"
    state = load(out)
    assert state["master"]["obs_norm.mean"].shape == (4,) and state["master"]["obs_norm.count"] > 1
    cfg, master, worker = evaluate.load_run(str(out))
    assert isinstance(master, SM.SetMaster)
    assert_same(master.state_dict(), state["master"])
    assert_same(worker.state_dict(), state["worker"])
    env = SM.SetEnv(S.configurations(), cfg["learners"])
    metrics = evaluate.evaluate(env, evaluate.maps_policy(master, worker), 2, 0)
    assert metrics["episodes"] == 2


@pytest.mark.parametrize("argv, clash", [(["--squash"], "--squash"),
                                         (["--route-obs", "--central-value"], "--route-obs, --central-value")])
def test_master_arch_set_refuses_the_switches_it_does_not_take(argv, clash, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        R.main(["--preset", "smoke", "--master-arch", "set", *argv, "--out", str(tmp_path / "run")])
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert exit_.value.code == 2 and errors == [f"error: --master-arch set: not with {clash}"]
    assert not (tmp_path / "run").exists()
