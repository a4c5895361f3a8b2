"""Tests for ppo.py: GAE by hand, the buffer, the clipped loss, the update loop, and two bandits
that a correct PPO must learn (one categorical, one diagonal-Gaussian policy)."""
import numpy as np
import pytest
import torch
import torch.nn as nn

from ppo import RolloutBuffer, compute_gae, concat_batches, ppo_loss, ppo_update

HAND_REWARDS = [1.0, 0.0, 2.0]
HAND_VALUES = [0.5, 1.0, 0.5]


def test_gae_three_steps_by_hand_truncated_bootstraps_last_value():
    """(GAE, Schulman et al. 2016, Eq. 16) with gamma = lam = 0.5, so gamma*lam = 0.25,
    r = (1, 0, 2), V = (0.5, 1, 0.5), cut by a time limit with V(s_3) = 2:
        delta_2 = 2 + 0.5*2   - 0.5 =  2.5     A_2 = 2.5
        delta_1 = 0 + 0.5*0.5 - 1   = -0.75    A_1 = -0.75 + 0.25*2.5      = -0.125
        delta_0 = 1 + 0.5*1   - 0.5 =  1       A_0 =  1    + 0.25*(-0.125) =  0.96875
    returns = A + V = (1.46875, 0.875, 3.0)."""
    adv, ret = compute_gae(HAND_REWARDS, HAND_VALUES, last_value=2.0, terminated=False,
                           gamma=0.5, lam=0.5)
    np.testing.assert_allclose(adv, [0.96875, -0.125, 2.5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ret, [1.46875, 0.875, 3.0], rtol=0, atol=1e-12)


def test_gae_three_steps_by_hand_terminated_ignores_last_value():
    """Same trajectory, but s_3 is terminal, so V(s_3) = 0 whatever last_value says:
        delta_2 = 2 - 0.5 = 1.5                A_2 = 1.5
        delta_1 = -0.75                        A_1 = -0.75 + 0.25*1.5      = -0.375
        delta_0 = 1                            A_0 =  1    + 0.25*(-0.375) =  0.90625
    returns = A + V = (1.40625, 0.625, 2.0)."""
    adv, ret = compute_gae(HAND_REWARDS, HAND_VALUES, last_value=2.0, terminated=True,
                           gamma=0.5, lam=0.5)
    np.testing.assert_allclose(adv, [0.90625, -0.375, 1.5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ret, [1.40625, 0.625, 2.0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("terminated", [True, False])
def test_gae_equals_naive_double_sum_of_discounted_td_residuals(terminated):
    """A_t = sum_{l=0}^{T-t-1} (gamma*lam)^l delta_{t+l} (GAE Eq. 16), with
    delta_t = r_t + gamma*V(s_{t+1}) - V(s_t) (PPO, Schulman et al. 2017, Eq. 12)."""
    rng = np.random.default_rng(0)
    T, gamma, lam, last_value = 7, 0.9, 0.8, 1.7
    rewards, values = rng.normal(size=T), rng.normal(size=T)
    next_values = np.append(values[1:], 0.0 if terminated else last_value)
    delta = rewards + gamma * next_values - values
    naive = [sum((gamma * lam) ** l * delta[t + l] for l in range(T - t)) for t in range(T)]
    adv, ret = compute_gae(rewards, values, last_value, terminated, gamma, lam)
    np.testing.assert_allclose(adv, naive, rtol=1e-12)
    np.testing.assert_allclose(ret, np.array(naive) + values, rtol=1e-12)


def test_buffer_gives_per_path_gae_for_two_paths_of_different_lengths_and_endings():
    """finish_path runs GAE on each path alone: a 3-step truncated path (bootstrapped) and a
    5-step terminated one, concatenated by get() (GAE Eq. 16)."""
    rng = np.random.default_rng(1)
    gamma, lam = 0.9, 0.8
    buffer = RolloutBuffer(gamma, lam)
    expected_adv, expected_ret = [], []
    for length, terminated, last_value in [(3, False, 2.0), (5, True, 0.0)]:
        rewards, values = rng.normal(size=length), rng.normal(size=length)
        for t in range(length):
            buffer.store(rng.normal(size=4), t % 2, rewards[t], values[t], -0.7)
        buffer.finish_path(last_value, terminated=terminated)
        adv, ret = compute_gae(rewards, values, last_value, terminated, gamma, lam)
        expected_adv.append(adv)
        expected_ret.append(ret)
    assert len(buffer) == 8
    batch = buffer.get()
    assert batch["obs"].shape == (8, 4) and batch["actions"].shape == (8,)
    assert all(v.dtype == torch.float32 for v in batch.values())
    np.testing.assert_allclose(batch["advantages"], np.concatenate(expected_adv), rtol=1e-6)
    np.testing.assert_allclose(batch["returns"], np.concatenate(expected_ret), rtol=1e-6)
    assert len(buffer) == 0  # get() clears


def test_extend_stores_a_path_exactly_as_storing_its_steps_one_by_one():
    """extend(T steps) is T calls of store: the same batch, bit for bit (float32 observations and
    actions, rewards and values kept as float64 until get)."""
    rng = np.random.default_rng(2)
    obs, actions = rng.normal(size=(4, 3)).astype(np.float32), rng.normal(size=(4, 2)).astype(np.float32)
    rewards, values, log_probs = rng.normal(size=4), rng.normal(size=4).astype(np.float32), rng.normal(size=4)
    one_by_one, at_once = RolloutBuffer(0.9, 0.8), RolloutBuffer(0.9, 0.8)
    for t in range(4):
        one_by_one.store(obs[t], actions[t], rewards[t], torch.tensor(values[t]), log_probs[t])
    at_once.extend(obs, actions, rewards, values, log_probs)
    for buffer in (one_by_one, at_once):
        buffer.finish_path(1.5, terminated=False)
    a, b = one_by_one.get(), at_once.get()
    assert all(torch.equal(a[key], b[key]) for key in a)


def test_buffer_get_on_unfinished_path_raises():
    """GAE needs to know how a path ends (bootstrap or not), so get() refuses an open path."""
    buffer = RolloutBuffer(gamma=0.99, lam=0.95)
    buffer.store(np.zeros(2), 0, 1.0, 0.0, 0.0)
    with pytest.raises(RuntimeError, match="unfinished"):
        buffer.get()


def test_concat_batches_joins_worker_batches_along_the_first_dimension():
    """One buffer per Worker, one update for the shared Worker weights (MAPS §3.7)."""
    a = {"obs": torch.zeros(2, 3), "returns": torch.zeros(2)}
    b = {"obs": torch.ones(4, 3), "returns": torch.ones(4)}
    merged = concat_batches([a, b])
    assert merged["obs"].shape == (6, 3) and merged["returns"].tolist() == [0, 0, 1, 1, 1, 1]


def policy_gradient(ratio, advantage, clip_range=0.2):
    """d loss / d new_log_prob for one sample with the given ratio and advantage."""
    new_log_prob = torch.tensor([float(np.log(ratio))], requires_grad=True)
    zero = torch.zeros(1)
    loss, _ = ppo_loss(new_log_prob, zero, torch.tensor([advantage]), zero, zero, zero,
                       clip_range, vf_coef=0.5, ent_coef=0.0)
    loss.backward()
    return new_log_prob.grad.item()


def test_clipped_loss_has_zero_gradient_once_ratio_leaves_the_trust_region():
    """L^CLIP = min(r A, clip(r, 1-eps, 1+eps) A) (PPO, Schulman et al. 2017, Eq. 7) is flat in
    r when A > 0 and r > 1+eps, or A < 0 and r < 1-eps; inside [1-eps, 1+eps] it is r A."""
    assert policy_gradient(ratio=1.5, advantage=1.0) == 0.0
    assert policy_gradient(ratio=0.5, advantage=-1.0) == 0.0
    assert policy_gradient(ratio=0.9, advantage=1.0) == pytest.approx(-0.9)  # -d(rA)/dlog r
    assert policy_gradient(ratio=0.5, advantage=1.0) == pytest.approx(-0.5)  # unclipped side


class CategoricalBandit(nn.Module):
    """Logits and value from a constant input; starts uniform over n_actions."""

    def __init__(self, n_actions=2):
        super().__init__()
        self.logits = nn.Parameter(torch.zeros(n_actions))
        self.v = nn.Linear(1, 1)

    def dist(self, obs):  # (B, 1) -> batch of B categoricals
        return torch.distributions.Categorical(logits=self.logits.expand(len(obs), -1))

    def evaluate_actions(self, obs, actions):  # (B, 1), (B,) -> three (B,)
        dist = self.dist(obs)
        return dist.log_prob(actions.long()), dist.entropy(), self.v(obs).squeeze(-1)


class GaussianBandit(nn.Module):
    """Diagonal Gaussian: mean from a linear layer, state-independent log-std (as in Spinning
    Up's MLPGaussianActor); log-prob and entropy summed over action dimensions."""

    def __init__(self, act_dim=1):
        super().__init__()
        self.mean = nn.Linear(1, act_dim)
        nn.init.zeros_(self.mean.weight)
        nn.init.zeros_(self.mean.bias)
        self.log_std = nn.Parameter(torch.zeros(act_dim))
        self.v = nn.Linear(1, 1)

    def dist(self, obs):  # (B, 1) -> Normal with batch shape (B, act_dim)
        return torch.distributions.Normal(self.mean(obs), self.log_std.exp())

    def evaluate_actions(self, obs, actions):  # (B, 1), (B, act_dim) -> three (B,)
        dist = self.dist(obs)
        return (dist.log_prob(actions).sum(-1), dist.entropy().sum(-1),
                self.v(obs).squeeze(-1))


def bandit_batch(model, reward_fn, n):
    """n one-step episodes (each terminal) of a bandit with constant observation 1."""
    buffer = RolloutBuffer(gamma=0.99, lam=0.95)
    obs = torch.ones(n, 1)
    with torch.no_grad():
        dist = model.dist(obs)
        actions = dist.sample()
        log_probs = dist.log_prob(actions)
        log_probs = log_probs.sum(-1) if log_probs.dim() == 2 else log_probs
        values = model.v(obs).squeeze(-1)
    for i in range(n):
        buffer.store(obs[i], actions[i], reward_fn(actions[i]), values[i], log_probs[i])
        buffer.finish_path(terminated=True)
    return buffer.get()


def train_bandit(model, reward_fn, iterations=4, n=256, lr=0.02):
    """A few rounds of collect-then-ppo_update with SB3's defaults, seeded."""
    torch.manual_seed(0)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, eps=1e-5)
    for _ in range(iterations):
        ppo_update(model, optimizer, bandit_batch(model, reward_fn, n), n_epochs=10,
                   batch_size=64, clip_range=0.2, vf_coef=0.5, ent_coef=0.0, max_grad_norm=0.5,
                   generator=torch.Generator().manual_seed(0))


def test_categorical_policy_learns_the_better_arm():
    """Reward 1 for arm 1, 0 for arm 0: the clipped surrogate (PPO Eq. 7) must push
    pi(arm 1) from 0.5 to near 1."""
    model = CategoricalBandit()
    train_bandit(model, reward_fn=lambda a: float(a == 1))
    assert torch.softmax(model.logits, -1)[1].item() > 0.9


def test_gaussian_policy_mean_moves_toward_the_best_action():
    """Reward -(a - 0.5)^2 for a 1-D action: the diagonal-Gaussian mean must move from 0 toward
    0.5 (PPO Eq. 7 with continuous actions)."""
    model = GaussianBandit()
    train_bandit(model, reward_fn=lambda a: -float((a[0] - 0.5) ** 2))
    assert model.mean.bias.item() + model.mean.weight.item() > 0.35


def random_batch(n=50, seed=0):
    """A made-up batch in RolloutBuffer.get()'s format for the update-loop tests."""
    g = torch.Generator().manual_seed(seed)
    return dict(obs=torch.ones(n, 1), actions=torch.randint(0, 2, (n,), generator=g).float(),
                log_probs=torch.full((n,), float(np.log(0.5))), values=torch.randn(n, generator=g),
                advantages=torch.randn(n, generator=g), returns=torch.randn(n, generator=g))


UPDATE_KWARGS = dict(n_epochs=3, batch_size=16, clip_range=0.2, vf_coef=0.5, ent_coef=0.01,
                     max_grad_norm=0.5)


def test_update_with_zero_learning_rate_has_ratio_one_so_no_kl_and_no_clipping():
    """Unchanged parameters mean pi = pi_old, r_t = 1 (PPO Eq. 6), so approx_kl = (r-1) - log r
    = 0 and no sample is clipped."""
    model = CategoricalBandit()
    optimizer = torch.optim.Adam(model.parameters(), lr=0.0)
    stats = ppo_update(model, optimizer, random_batch(), **UPDATE_KWARGS)
    assert stats["approx_kl"] == 0.0 and stats["clip_fraction"] == 0.0
    assert set(stats) == {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction",
                          "explained_variance"}


def test_normalized_advantages_make_the_policy_step_independent_of_their_scale():
    """Per-minibatch normalization (SB3 normalize_advantage=True): advantages A and 100 A + 5
    give the same policy step, since only their z-scores enter PPO Eq. 7."""
    logits = []
    for scale, shift in [(1.0, 0.0), (100.0, 5.0)]:
        model = CategoricalBandit()
        batch = random_batch()
        batch["advantages"] = scale * batch["advantages"] + shift
        ppo_update(model, torch.optim.SGD(model.parameters(), lr=0.1), batch,
                   generator=torch.Generator().manual_seed(0),
                   **{**UPDATE_KWARGS, "vf_coef": 0.0, "ent_coef": 0.0, "max_grad_norm": 1e9})
        logits.append(model.logits.detach().clone())
    assert not torch.equal(logits[0], torch.zeros(2))
    torch.testing.assert_close(logits[0], logits[1], rtol=0, atol=1e-5)


def test_update_keeps_the_last_partial_minibatch_like_sb3():
    """50 samples in minibatches of 16 are 16, 16, 16, 2 per epoch (SB3's RolloutBuffer.get)."""
    model = CategoricalBandit()
    sizes, evaluate = [], model.evaluate_actions

    def recording_evaluate(obs, actions):
        sizes.append(len(obs))
        return evaluate(obs, actions)

    model.evaluate_actions = recording_evaluate
    ppo_update(model, torch.optim.Adam(model.parameters()), random_batch(), **UPDATE_KWARGS)
    assert sizes == [16, 16, 16, 2] * 3


def test_update_is_deterministic_given_seeds():
    """Same initial weights, batch and shuffling generator give bit-identical weights; the update
    did move them, and another shuffling seed (other minibatches) moves them elsewhere."""
    params = []
    for shuffle_seed in (3, 3, 4):
        torch.manual_seed(0)
        model = CategoricalBandit()
        initial = [p.detach().clone() for p in model.parameters()]
        ppo_update(model, torch.optim.Adam(model.parameters(), lr=0.01), random_batch(),
                   generator=torch.Generator().manual_seed(shuffle_seed), **UPDATE_KWARGS)
        params.append([p.detach().clone() for p in model.parameters()])
        assert not all(torch.equal(a, b) for a, b in zip(initial, params[-1]))
    assert all(torch.equal(a, b) for a, b in zip(params[0], params[1]))
    assert not all(torch.equal(a, b) for a, b in zip(params[0], params[2]))


def test_update_rejects_values_of_shape_b_by_1():
    """A (B, 1) value against (B,) returns would broadcast to (B, B) in the MSE; fail loudly."""
    model = CategoricalBandit()
    evaluate = model.evaluate_actions

    def column_value_evaluate(obs, actions):
        log_prob, entropy, _ = evaluate(obs, actions)
        return log_prob, entropy, torch.zeros(len(obs), 1)  # (B, 1): the classic mistake

    model.evaluate_actions = column_value_evaluate
    with pytest.raises(ValueError, match="shape"):
        ppo_update(model, torch.optim.Adam(model.parameters()), random_batch(), **UPDATE_KWARGS)


def test_value_norm_takes_the_value_loss_on_standardized_returns_so_their_scale_does_not_matter():
    """value_norm (MAPPO's ValueNorm, Yu et al. 2022; research.train's --central-value): the
    statistics take in the batch's returns, and the value loss compares standardized predictions
    and returns. A Worker whose value head predicts the standardized return, updated on returns R and
    on 1000 R + 50 (SGD, no clipping), takes the same steps and reports the same value loss; with
    no value_norm the same update on 1000 R + 50 moves its value net elsewhere."""
    from research.networks import LeverWorker
    torch.manual_seed(0)
    rows, actions, returns = torch.randn(40, 28), torch.randint(0, 2, (40,)).float(), 3 * torch.randn(40) + 1
    advantages = torch.randn(40)

    def update(scale, shift, normalized):
        torch.manual_seed(1)
        worker = LeverWorker(central_value=True)
        with torch.no_grad():
            log_probs = worker.evaluate_actions(rows, actions)[0]
        batch = dict(obs=rows, actions=actions, log_probs=log_probs, advantages=advantages,
                     returns=scale * returns + shift, values=torch.zeros(40))
        stats = ppo_update(worker, torch.optim.SGD(worker.parameters(), lr=0.01), batch,
                           value_norm=worker.value_norm if normalized else None,
                           generator=torch.Generator().manual_seed(0), **{**UPDATE_KWARGS, "max_grad_norm": 1e9})
        return worker, stats

    (small, small_stats), (large, large_stats) = update(1.0, 0.0, True), update(1000.0, 50.0, True)
    for a, b in zip(small.value_net.parameters(), large.value_net.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    assert small_stats["value_loss"] == pytest.approx(large_stats["value_loss"], rel=1e-4)
    assert large.value_norm.mean.item() == pytest.approx(1000 * returns.mean().item() + 50, rel=1e-4)
    plain, _ = update(1000.0, 50.0, False)
    assert not all(torch.allclose(a, b, atol=1e-3) for a, b in zip(small.value_net.parameters(),
                                                                     plain.value_net.parameters()))
