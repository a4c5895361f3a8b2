"""Tests for maps.py: the paper's network facts as assertions (MAPS §3.3-3.6, Eqs. 4-6)."""

import math

import numpy as np
import pytest
import torch
import torch.nn as nn


import env as E
from maps import ACCELERATE, DECELERATE, Master, Worker, proto_plan, worker_obs
from scenarios import Scenario, V

# Networks this small run fastest on one thread; with several threads on a busy 2-core machine,
# building one Master took ~0.75 s instead of ~5 ms (OpenMP oversubscription).
torch.set_num_threads(1)


def widths(net):
    """[in, hidden..., out] of the nn.Linear layers in order."""
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    for a, b in zip(linears[:-1], linears[1:]):
        assert a.out_features == b.in_features
    return [linears[0].in_features] + [m.out_features for m in linears]


def test_master_layers_are_128_256_128_for_policy_and_value():
    """MAPS §3.6: three-layer networks (128, 256, 128) on 4*N_max = 20 inputs; d = 4 outputs."""
    master = Master(n_max=5, proto_dim=4)
    assert widths(master.policy_net) == [20, 128, 256, 128, 4]
    assert widths(master.value_net) == [20, 128, 256, 128, 1]
    assert isinstance(master.policy_net[-1], nn.Tanh)  # Eq. 5: tanh output layer


def test_worker_layers_are_64_32_16_8_for_policy_and_value():
    """MAPS §3.6: separate policy and value networks (64, 32, 16, 8; ReLU), 2 actions, input 8."""
    worker = Worker(proto_dim=4)
    assert widths(worker.policy_net) == [8, 64, 32, 16, 8, 2]
    assert widths(worker.value_net) == [8, 64, 32, 16, 8, 1]
    hidden_acts = [m for m in worker.policy_net if not isinstance(m, nn.Linear)]
    assert len(hidden_acts) == 4 and all(isinstance(m, nn.ReLU) for m in hidden_acts)


@pytest.mark.parametrize("index, target_speed", [(ACCELERATE, 25.0), (DECELERATE, 15.0)])
def test_the_worker_logit_named_accelerate_makes_the_env_raise_the_target_speed_by_5(index, target_speed):
    """MAPS §3.4.2: A_W = {accelerate, decelerate}, +-5 m/s on the target speed. maps.py names the
    Worker's two logits and env.py reads the actions with constants of its own; they must agree,
    so a Worker whose largest logit is maps.ACCELERATE makes the env's vehicle go from 20 to
    25 m/s target speed, and one whose largest is maps.DECELERATE to 15 m/s."""
    assert (DECELERATE, ACCELERATE) == (E.DECELERATE, E.ACCELERATE) == (0, 1)
    worker = Worker(proto_dim=4)
    with torch.no_grad():                      # logits = bias: index `index` wins whatever the input
        worker.policy_net[-1].weight.zero_()
        worker.policy_net[-1].bias.copy_(torch.nn.functional.one_hot(torch.tensor(index), 2).float())
    env = E.IntersectionEnv([Scenario("one", (V("S", 75, "straight", True),))], n_learners=1)
    obs, info = env.reset(seed=0)
    assert info["target_speed"].tolist() == [E.INITIAL_SPEED] == [20.0]
    action, _, _ = worker.act(worker_obs(obs["workers"], torch.zeros(4)), deterministic=True)
    assert action.tolist() == [index]
    *_, info = env.step(action.numpy())
    assert info["target_speed"].tolist() == [target_speed]
    assert abs(target_speed - E.INITIAL_SPEED) == E.DELTA_SPEED == 5.0


@pytest.mark.parametrize("d", [2, 4, 8, 16])
def test_worker_input_size_is_four_plus_proto_dim(d):
    """Eq. 4: s^{W_i} in R^{4+d}, whatever the fleet size (MAPS §3.3.2; d swept in §5)."""
    worker = Worker(proto_dim=d)
    assert widths(worker.policy_net)[0] == 4 + d
    assert widths(worker.value_net)[0] == 4 + d
    obs = worker_obs(torch.randn(3, 4), torch.randn(d))
    assert obs.shape == (3, 4 + d)
    assert worker.act(obs)[0].shape == (3,)


def test_worker_obs_broadcasts_one_proto_plan_to_every_learner():
    """Eq. 4 and §3.4.1: one z is broadcast to all Workers, each row keeps its own kinematics."""
    kin = torch.arange(12.0).reshape(3, 4)
    z = torch.tensor([0.1, -0.2, 0.3, -0.4])
    obs = worker_obs(kin, z)
    assert torch.equal(obs[:, :4], kin)
    assert torch.equal(obs[:, 4:], z.expand(3, 4))


def test_worker_obs_takes_the_envs_numpy_rows_and_a_batch_of_proto_plans_row_by_row():
    """worker_obs reads env.py's obs["workers"] (a float32 numpy (k, 4)) as it comes; a (k, d)
    batch of z (the stored proto-plans of a Worker buffer) is joined row by row, not broadcast."""
    kin = np.arange(12, dtype=np.float32).reshape(3, 4) / 10
    zs = torch.tensor([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    obs = worker_obs(kin, zs)
    assert obs.dtype == torch.float32 and obs.shape == (3, 6)
    assert torch.equal(obs[:, :4], torch.from_numpy(kin)) and torch.equal(obs[:, 4:], zs)
    assert torch.equal(Worker().observe(kin, zs, np.ones((3, 20), np.float32)), obs)   # the Worker's rows: no s^M


def test_worker_obs_treats_proto_plan_as_data_so_no_gradient_reaches_master():
    """Module docstring / Algorithm 1: a Worker loss must not update theta_M."""
    master, worker = Master(), Worker()
    z = master(torch.randn(20))  # a z that still carries the Master's graph
    loss = worker.value(worker_obs(torch.randn(3, 4), z)).sum()
    loss.backward()
    assert all(p.grad is None for p in master.parameters())


def test_proto_plan_is_the_tanh_mean_or_the_sampled_action_itself_and_zero_without_a_master():
    """Eq. 5 / Eq. 9: without an action z is the Master's tanh mean, with its graph; with a sampled
    action (training) z is that action itself; use_master=False gives zeros of z's shape (Eq. 11)."""
    torch.manual_seed(0)
    master, obs = Master(), torch.randn(3, 20)
    action = master.act(obs)[0]
    assert torch.equal(master.proto_plan(obs), master(obs)) and master.proto_plan(obs).requires_grad
    assert master.proto_plan(obs, action) is action and proto_plan(master, obs, action=action) is action
    assert torch.equal(proto_plan(master, obs), master(obs))
    assert torch.equal(proto_plan(master, obs, use_master=False, action=action), torch.zeros(3, 4))
    assert torch.equal(proto_plan(master, obs[0], use_master=False), torch.zeros(4))


def test_deterministic_proto_plan_is_tanh_mean_inside_unit_box():
    """Eq. 5: z in (-1, 1)^d; Eq. 9 / eq:proto_trained: evaluation uses the tanh mean itself.

    Strictly inside for inputs of the env's size (metres, m/s). For inputs of 1e6 the bound is
    closed: float32 tanh rounds to exactly +-1 once |x| > ~9.1, so only |z| <= 1 can hold.
    """
    torch.manual_seed(0)
    master = Master()
    obs = torch.randn(64, 20) * 100.0  # positions up to ~100 m, speeds ~20 m/s
    z, _, _ = master.act(obs, deterministic=True)
    assert torch.equal(z, master(obs).detach())
    assert torch.allclose(z, torch.tanh(master.policy_net[:-1](obs)).detach())
    assert z.abs().max() < 1.0

    huge = torch.randn(64, 20) * 1e6
    z_huge, log_prob, value = master.act(huge, deterministic=True)
    assert torch.isfinite(z_huge).all() and torch.isfinite(log_prob).all()
    assert z_huge.abs().max() <= 1.0
    assert (z_huge.abs() > 0.99).any()  # really saturated, so the bound was tested


def test_sampled_proto_plan_is_gaussian_around_tanh_mean_and_may_leave_the_box():
    """MAPS §3.4.1 as a PPO action: z = tanh mean + std * eps, not squashed again (see Master)."""
    torch.manual_seed(0)
    master = Master()
    obs = torch.randn(2000, 20)
    z, _, _ = master.act(obs)
    noise = z - master(obs).detach()
    assert abs(noise.std().item() - 1.0) < 0.05  # log_std init 0 -> std 1
    assert (z.abs() > 1).any()


def test_one_worker_parameter_set_serves_all_learners():
    """MAPS §3.6: all Workers share theta_W; a (k, 4+d) batch equals acting row by row."""
    torch.manual_seed(0)
    worker = Worker()
    obs = worker_obs(torch.randn(5, 4), torch.randn(4))
    batch_logits = worker(obs)
    row_logits = torch.stack([worker(row) for row in obs])
    assert torch.allclose(batch_logits, row_logits, atol=1e-6)
    a_batch, _, v_batch = worker.act(obs, deterministic=True)
    for i, row in enumerate(obs):
        a_i, _, v_i = worker.act(row, deterministic=True)
        assert a_i.item() == a_batch[i].item()
        assert torch.allclose(v_i, v_batch[i], atol=1e-6)
    # one module: no per-learner copies hiding inside
    assert not any(isinstance(m, (nn.ModuleList, nn.ModuleDict)) for m in worker.modules())
    assert sum(p.numel() for p in worker.parameters()) == 3338 + 3329


def test_master_evaluate_actions_sums_gaussian_log_prob_over_dims():
    """Diagonal Gaussian over z (MAPS §3.4.1): log pi(z|s) = sum_j log N(z_j; mu_j, sigma_j)."""
    torch.manual_seed(0)
    master = Master()
    obs, actions = torch.randn(7, 20), torch.randn(7, 4)
    log_prob, entropy, value = master.evaluate_actions(obs, actions)
    expected = master.distribution(obs).log_prob(actions).sum(-1)
    assert log_prob.shape == entropy.shape == value.shape == (7,)
    assert torch.allclose(log_prob, expected)
    # by hand at sigma = 1: -0.5 * sum((z - mu)^2) - d/2 * log(2 pi)
    mu = master(obs)
    by_hand = -0.5 * ((actions - mu) ** 2).sum(-1) - 2 * math.log(2 * math.pi)
    assert torch.allclose(log_prob, by_hand, atol=1e-5)
    _, act_log_prob, act_value = master.act(obs[:1], deterministic=False)
    assert act_log_prob.shape == act_value.shape == (1,)


def test_fresh_master_entropy_is_d_times_half_log_two_pi_e():
    """Entropy 0.5 * log(2 pi e sigma^2) per dim, summed over d; log_std = 0 is SB3's default."""
    for d in (2, 4):
        master = Master(proto_dim=d)
        _, entropy, _ = master.evaluate_actions(torch.randn(3, 20), torch.zeros(3, d))
        expected = d * 0.5 * math.log(2 * math.pi * math.e)
        assert torch.allclose(entropy, torch.full((3,), expected))


def test_worker_deterministic_action_is_argmax_of_logits():
    """Eq. 6 at evaluation (MAPS §4.2.4, deterministic): the most probable of the two actions."""
    torch.manual_seed(0)
    worker = Worker()
    with torch.no_grad():  # spread the logits so both actions occur
        worker.policy_net[-1].weight.mul_(300.0)
    obs = torch.randn(256, 8) * 3
    action, log_prob, _ = worker.act(obs, deterministic=True)
    logits = worker(obs)
    assert torch.equal(action, logits.argmax(-1))
    assert set(action.tolist()) == {DECELERATE, ACCELERATE}
    assert action.dtype == torch.long
    log_softmax = torch.log_softmax(logits, -1)  # (B, 2)
    assert torch.allclose(log_prob, log_softmax.gather(1, action[:, None])[:, 0], atol=1e-6)
    lp, ent, v = worker.evaluate_actions(obs, action)
    assert torch.allclose(lp, log_prob) and ent.shape == v.shape == (256,)


@pytest.mark.parametrize("cls", [Master, Worker])
def test_policy_loss_moves_only_policy_params_and_value_loss_only_value_params(cls):
    """MAPS §3.6: separate policy and value networks, so each loss touches only its own network."""
    torch.manual_seed(0)
    net = cls()
    if isinstance(net, Master):
        obs, actions = torch.randn(8, 20), torch.randn(8, 4)
        policy_params = list(net.policy_net.parameters()) + [net.log_std]
    else:
        obs, actions = torch.randn(8, 8), torch.randint(0, 2, (8,))
        policy_params = list(net.policy_net.parameters())
    value_params = list(net.value_net.parameters())

    net.zero_grad(set_to_none=True)
    log_prob, entropy, value = net.evaluate_actions(obs, actions)
    (-(log_prob.mean() + 0.01 * entropy.mean())).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy_params)
    assert all(p.grad is None for p in value_params)

    net.zero_grad(set_to_none=True)
    _, _, value = net.evaluate_actions(obs, actions)
    ((value - 1.0) ** 2).mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in value_params)
    assert all(p.grad is None for p in policy_params)


def test_init_is_sb3_orthogonal_with_small_policy_output():
    """Paper silent; SB3 ortho_init: gain sqrt(2) hidden, 0.01 policy, 1 value head, zero bias."""
    worker = Worker()
    first, pi_head = worker.policy_net[0], worker.policy_net[-1]
    v_head = worker.value_net[-1]
    w = first.weight  # (64, 8): orthonormal columns scaled by sqrt(2)
    assert torch.allclose(w.T @ w, 2.0 * torch.eye(8), atol=1e-5)
    assert torch.allclose(pi_head.weight @ pi_head.weight.T, 1e-4 * torch.eye(2), atol=1e-8)
    assert torch.allclose(v_head.weight @ v_head.weight.T, torch.eye(1), atol=1e-5)
    assert all(torch.all(m.bias == 0) for m in worker.modules() if isinstance(m, nn.Linear))


def test_running_norm_merges_batches_into_the_mean_and_variance_of_all_data():
    """RunningNorm (ours) keeps the statistics of everything it was updated with, so two
    batches give the mean and (population) variance of their union, and standardizes with them."""
    from maps import RunningNorm
    a, b = torch.randn(50, 3) * 2 + 1, torch.randn(70, 3) - 4
    norm = RunningNorm(3)
    norm.update(a)
    norm.update(b)
    both = torch.cat([a, b])
    assert torch.allclose(norm.mean, both.mean(0), atol=1e-4)
    assert torch.allclose(norm.var, both.var(0, unbiased=False), atol=1e-3)
    z = norm(both)
    assert torch.allclose(z.mean(0), torch.zeros(3), atol=1e-3) and torch.allclose(z.std(0), torch.ones(3), atol=1e-2)


def test_worker_obs_norm_standardizes_the_kinematics_but_not_the_proto_plan():
    """With obs_norm, only the first four entries (Eq. 4's own kinematics) are standardized; z
    reaches the policy as it is."""
    worker = Worker(proto_dim=4, obs_norm=True)
    worker.obs_norm.update(torch.tensor([[10.0, 10, 10, 10], [30.0, 30, 30, 30]]))   # mean 20, std 10
    obs = torch.tensor([[30.0, 10, 20, 20, 0.5, -0.5, 0.25, 0.0]])
    assert torch.allclose(worker.normalized(obs), torch.tensor([[1.0, -1, 0, 0, 0.5, -0.5, 0.25, 0.0]]), atol=1e-3)
