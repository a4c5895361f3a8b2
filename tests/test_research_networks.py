"""Tests for research/networks.py: the research variants of the MAPS networks (docs/levers.md), and
that each builds on maps.py's networks without changing them when it is off."""

import torch
import torch.nn as nn
from torch.distributions import Normal

from maps import Master, Worker, worker_obs
from research.networks import LeverMaster, LeverWorker, SquashedMaster, ThroughProtoPlan, make_networks

torch.set_num_threads(1)


def widths(net):
    """[in, hidden..., out] of the nn.Linear layers in order."""
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    return [linears[0].in_features] + [m.out_features for m in linears]


def test_variants_that_are_off_are_the_papers_networks_bit_for_bit():
    """Built from the same seed, a LeverWorker with no option, a LeverMaster and a SquashedMaster
    are maps.py's: the same parameters in the same order, so a research run with no switch trains
    as train.py does. Only a LeverWorker that reads s^M appends it to the rows it observes."""
    for plain, variant in ((Worker, LeverWorker), (Master, LeverMaster), (Master, SquashedMaster)):
        torch.manual_seed(0)
        a = plain().state_dict()
        torch.manual_seed(0)
        b = variant().state_dict()
        assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)
    assert not LeverWorker().reads_master_obs and LeverWorker(central_value=True).reads_master_obs
    kinematics, z, m_obs = torch.randn(3, 4), torch.randn(4), torch.randn(20)
    assert torch.equal(LeverWorker().observe(kinematics, z, m_obs), worker_obs(kinematics, z))
    for reader in (LeverWorker(central_value=True), LeverWorker(sees_all=True), LeverWorker(reads_master_obs=True)):
        rows = reader.observe(kinematics, z, m_obs)
        assert torch.equal(rows, torch.cat([worker_obs(kinematics, z), m_obs.expand(3, 20)], -1))


def test_squashed_master_samples_inside_the_box_and_its_log_prob_has_the_tanh_jacobian():
    """SquashedMaster (--squash, ours): the stored action is u ~ N(mean, std) and the Workers get
    z = tanh(u), so log pi = log N(u) - sum log(1 - tanh(u)^2) and every z lies in [-1, 1]."""
    torch.manual_seed(0)
    master = SquashedMaster(proto_dim=3, log_std_init=1.0)
    obs = torch.randn(64, 20)
    u, log_prob, _ = master.act(obs)
    z = master.proto_plan(obs, u)
    assert z.abs().max() <= 1 and torch.equal(z, torch.tanh(u))
    assert torch.equal(master.proto_plan(obs), torch.tanh(master.policy_net(obs)))
    dist = Normal(master.policy_net(obs), master.log_std.exp())
    expected = (dist.log_prob(u) - torch.log(1 - torch.tanh(u.double()) ** 2).float()).sum(-1)
    assert torch.allclose(log_prob, expected, atol=1e-3)
    new_log_prob, _, _ = master.evaluate_actions(obs, u)
    assert torch.allclose(new_log_prob, log_prob, atol=1e-5)
    assert torch.isfinite(master.evaluate_actions(obs[:1], torch.full((1, 3), 30.0))[0]).all()
    assert torch.allclose(master(obs), torch.tanh(master.policy_net(obs)))


# --- the levers (docs/levers.md) -------------------------------------------------------
READER = LeverWorker(reads_master_obs=True)     # --differentiable-proto's Worker: its rows carry s^M


def worker_rows(seed=0, k=6):
    """k Worker rows [kinematics, a sampled z, s^M] as run_episodes stores them with s^M, their
    actions and a Master."""
    torch.manual_seed(seed)
    master, m_obs = Master(), torch.randn(k, 20)
    z = master.act(m_obs)[0]                                    # (k, 4) sampled, off the mean
    return master, READER.observe(torch.randn(k, 4), z, m_obs), torch.randint(0, 2, (k,))


def master_grads(master):
    return {name: p.grad for name, p in master.named_parameters()}


def test_differentiable_proto_a_worker_loss_gives_the_masters_policy_a_gradient_and_without_it_none():
    """Lever a (--differentiable-proto): through ThroughProtoPlan a Worker policy loss reaches
    every layer of the Master's policy net, but neither its value net nor its log-std; the same
    loss on the stored rows (the plain Worker, flag off) leaves every Master gradient at exactly
    nothing. The value loss reaches no Master parameter either way."""
    master, rows, actions = worker_rows()
    worker = LeverWorker(reads_master_obs=True)
    log_prob, _, _ = ThroughProtoPlan(master, worker).evaluate_actions(rows, actions)
    (-log_prob.sum()).backward()
    grads = master_grads(master)
    assert all(g is not None and g.abs().sum() > 0 for n, g in grads.items() if n.startswith("policy_net"))
    assert all(grads[n] is None for n in grads if not n.startswith("policy_net"))
    master.zero_grad(set_to_none=True)
    log_prob, _, _ = worker.evaluate_actions(rows, actions)
    (-log_prob.sum()).backward()
    assert all(g is None for g in master_grads(master).values())
    _, _, value = ThroughProtoPlan(master, worker).evaluate_actions(rows, actions)
    value.pow(2).sum().backward()
    assert all(g is None for g in master_grads(master).values())


def test_differentiable_proto_keeps_the_values_the_worker_acted_on_so_ppos_ratio_starts_at_one():
    """The recomputed z = z + mean - stop_gradient(mean) has the stored (sampled) z's value, not
    the mean's: log-probabilities, entropies and values equal the plain Worker's on the stored
    rows, bit for bit up to float rounding."""
    master, rows, actions = worker_rows(1)
    worker = LeverWorker(reads_master_obs=True)
    with torch.no_grad():
        through = ThroughProtoPlan(master, worker).evaluate_actions(rows, actions)
        plain = worker.evaluate_actions(rows, actions)
        at_mean = worker.evaluate_actions(worker_obs(rows[:, :4], master(rows[:, 8:])), actions)
    for a, b in zip(through, plain):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    assert not torch.allclose(at_mean[0], plain[0])      # the sample is not the mean: it matters


def test_central_value_reads_s_m_and_the_policy_input_is_unchanged():
    """Lever b (--central-value, MAPPO): the value net's input is 4 + d + 4*N_max = 28, the layer
    widths stay 64-32-16-8; the policy net still reads 4 + d = 8, and the logits of a row with s^M
    are those of its first 8 columns. Changing s^M changes the value, not the action."""
    worker = LeverWorker(proto_dim=4, central_value=True, n_max=5)
    assert widths(worker.value_net) == [28, 64, 32, 16, 8, 1]
    assert widths(worker.policy_net) == [8, 64, 32, 16, 8, 2]
    assert widths(Worker(proto_dim=4).value_net)[0] == 8
    _, rows, _ = worker_rows(2)
    other = rows.clone()
    other[:, 8:] = torch.randn(len(rows), 20)
    assert torch.equal(worker(rows), worker(rows[:, :8])) and torch.equal(worker(rows), worker(other))
    assert not torch.allclose(worker.value(rows), worker.value(other))


def test_a_worker_that_sees_all_reads_s_m_in_its_policy_and_value():
    """Diagnostic h (--worker-sees-all): policy and value both read 4 + d + 4*N_max = 28 inputs,
    the hidden widths stay 64-32-16-8, and changing s^M changes the logits (with lever b alone it
    does not). ThroughProtoPlan still finds z right after the own state."""
    worker = LeverWorker(proto_dim=4, n_max=5, sees_all=True)
    assert widths(worker.policy_net) == [28, 64, 32, 16, 8, 2] and widths(worker.value_net) == [28, 64, 32, 16, 8, 1]
    assert worker.own_dim == 8 and worker.reads_master_obs
    with torch.no_grad():
        worker.policy_net[-1].weight.normal_()           # the 0.01 output gain makes the logits nearly equal
    _, rows, _ = worker_rows(2)
    other = rows.clone()
    other[:, 8:] = torch.randn(len(rows), 20)
    assert not torch.allclose(worker(rows), worker(other))


def test_central_value_predicts_the_standardized_return_and_gives_it_back_in_the_returns_units():
    """ValueNorm (MAPPO): value = mean + std * head, with the running mean and std of the returns
    it has taken in; a fresh one (mean 0, var 1) passes the head through."""
    worker = LeverWorker(central_value=True)
    _, rows, _ = worker_rows(3)
    with torch.no_grad():
        head = worker.value_net(rows).squeeze(-1)
        assert torch.allclose(worker.value(rows), head)
        worker.value_norm.update(torch.tensor([100.0, 300.0]))    # mean 200, variance 10,000
        assert torch.allclose(worker.value(rows), 200 + 100 * head, rtol=1e-4)


def test_route_obs_widens_only_the_first_layers_to_7_features_per_vehicle():
    """Diagnostic g (--route-obs, ours): 7 features per vehicle give the Master 7*N_max = 35 inputs
    and the Worker 7 + d = 11 (its centralized value 11 + 35 = 46); the hidden layers stay
    128-256-128 and 64-32-16-8, the observation statistics cover the 7 features, and
    research.networks.make_networks builds them from a run's config. ThroughProtoPlan slices such rows
    the same way: its log-probabilities are the plain Worker's."""
    master, worker = make_networks({"proto_dim": 4, "route_obs": True, "obs_norm": True})
    assert widths(master.policy_net) == [35, 128, 256, 128, 4] and widths(master.value_net)[0] == 35
    assert widths(worker.policy_net) == [11, 64, 32, 16, 8, 2] and widths(worker.value_net)[0] == 11
    assert worker.obs_norm.mean.shape == (7,) and master.obs_norm.mean.shape == (35,)
    central = LeverWorker(proto_dim=4, central_value=True, n_max=5, features=7)
    assert widths(central.value_net) == [46, 64, 32, 16, 8, 1]
    plain_master, plain_worker = make_networks({"proto_dim": 4})
    assert widths(plain_master.policy_net)[0] == 20 and widths(plain_worker.policy_net)[0] == 8
    s_m = torch.randn(6, 35)
    rows = central.observe(torch.randn(6, 7), torch.randn(6, 4), s_m[0])      # (6, 7 + 4 + 35)
    assert rows.shape == (6, 46)
    actions = torch.tensor([0, 1, 0, 1, 1, 0])
    through = ThroughProtoPlan(master, worker).evaluate_actions(rows, actions)
    torch.testing.assert_close(through[0], worker.evaluate_actions(rows, actions)[0], rtol=0, atol=1e-6)
