"""Proximal Policy Optimization with Generalized Advantage Estimation, in one file.

The learner behind both the Master and the Workers of MAPS (MAPS §3.7). It knows nothing about
cars or proto-plans and imports nothing from this project, so it can be copied out alone.
In the order they run:

    RolloutBuffer.store / finish_path  trajectories in (store: a step; extend: many steps),
                                       GAE per trajectory (compute_gae:
                                       GAE, Schulman et al. 2016, Eq. 16; PPO Eqs. 11-12)
    RolloutBuffer.get                  one batch of tensors (concat_batches merges several)
    ppo_update                         minibatch SGD on ppo_loss, the clipped surrogate
                                       (PPO, Schulman et al. 2017, Eq. 7) + value + entropy (Eq. 9)

PPO itself never sees the action distribution: the model returns log-probabilities and
entropies from `evaluate_actions(obs, actions)`, so categorical (Worker) and diagonal-Gaussian
(Master) policies share this code. Details follow Stable-Baselines3, the library the paper
names (MAPS App. A): value targets = advantages + values, per-minibatch advantage
normalization, unclipped value loss.

Run `python ppo.py` to train CartPole-v1 with nothing but this module (and gymnasium): the file
can be copied out alone, demonstration included.
"""
import argparse
import math
import random
import time
from collections import defaultdict

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


# ---------------------------------------------------------------------------------------------
# Advantages


def compute_gae(rewards, values, last_value, terminated, gamma, lam):
    """GAE-lambda advantages and value targets for ONE trajectory s_0, ..., s_{T-1} (then s_T).

    (GAE, Schulman et al. 2016, Eq. 16): A_t = sum_l (gamma*lam)^l delta_{t+l}, computed backwards
    as A_t = delta_t + gamma*lam*A_{t+1}, with delta_t = r_t + gamma*V(s_{t+1}) - V(s_t)
    (PPO, Schulman et al. 2017, Eq. 12).

    rewards, values: (T,) arrays, r_t and V(s_t).
    last_value: V(s_T), used only when terminated is False.
    terminated: True if s_T is a true terminal state, so V(s_T) = 0 (no bootstrap). False if the
        trajectory was cut (time limit, end of the buffer), so we bootstrap with last_value.
    Returns (advantages, returns), both (T,) float64. returns = advantages + values, the
    lambda-return used as value target by SB3 and CleanRL (Spinning Up uses rewards-to-go instead).
    """
    rewards, values = np.asarray(rewards, np.float64), np.asarray(values, np.float64)
    advantages = np.zeros_like(rewards)
    next_value = 0.0 if terminated else float(last_value)
    gae = 0.0
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_value - values[t]  # delta_t (PPO Eq. 12)
        gae = delta + gamma * lam * gae  # A_t = delta_t + gamma*lam*A_{t+1} (GAE Eq. 16)
        advantages[t] = gae
        next_value = values[t]
    return advantages, advantages + values


# ---------------------------------------------------------------------------------------------
# Rollout storage


class RolloutBuffer:
    """Growable storage for trajectories of varying length, in the shape of Spinning Up's buffer.

    MAPS keeps one buffer for the Master and one per Worker (MAPS §3.7); use `concat_batches`
    to merge the Workers' batches into one, since the Workers share their weights.
    """

    def __init__(self, gamma, lam):
        self.gamma, self.lam = gamma, lam
        self._clear()

    def _clear(self):
        self.obs, self.actions, self.rewards, self.values, self.log_probs = [], [], [], [], []
        self.advantages, self.returns = [], []  # one array per finished path
        self.path_start = 0  # index of the first step of the current, unfinished path

    def __len__(self):
        """Number of stored steps, finished paths and the current one together."""
        return len(self.rewards)

    def store(self, obs, action, reward, value, log_prob):
        """Append one step: obs s_t (obs_dim,), action a_t (int, or (act_dim,) floats),
        reward r_t, value V(s_t) and log pi(a_t | s_t) under the policy that acted."""
        self.obs.append(np.asarray(obs, np.float32))
        self.actions.append(np.asarray(action, np.float32))
        self.rewards.append(float(reward))
        self.values.append(float(value))
        self.log_probs.append(float(log_prob))

    def extend(self, obs, actions, rewards, values, log_probs):
        """Append T steps at once, the arrays' first axis (T calls of store, in one)."""
        self.obs.extend(np.asarray(obs, np.float32))
        self.actions.extend(np.asarray(actions, np.float32))
        self.rewards.extend(np.asarray(rewards, np.float64).tolist())
        self.values.extend(np.asarray(values, np.float64).tolist())
        self.log_probs.extend(np.asarray(log_probs, np.float64).tolist())

    def finish_path(self, last_value=0.0, terminated=True):
        """Close the current trajectory and compute its advantages and returns.

        Call it when an episode ends or when you stop collecting in the middle of one.
        - True terminal state (crash, goal, pole fell): terminated=True; V(s_T) = 0.
        - Cut short, by a time limit (gymnasium's `truncated`) or because the rollout is over:
          terminated=False, last_value=V(s_T), the critic's value of the observation after the
          last step. The episode did not end, so its future rewards are estimated, not zero.
        A path with no steps (e.g. an episode ended exactly at the end of the rollout) is a no-op.
        """
        path = slice(self.path_start, len(self.rewards))
        adv, ret = compute_gae(self.rewards[path], self.values[path], last_value, terminated,
                               self.gamma, self.lam)
        self.advantages.append(adv)
        self.returns.append(ret)
        self.path_start = len(self.rewards)

    def get(self):
        """Return every stored step as a dict of float32 tensors, then empty the buffer.

        Keys and shapes (N = len(self)): obs (N, obs_dim), actions (N,) or (N, act_dim),
        log_probs, values, advantages, returns (N,).
        """
        if self.path_start != len(self.rewards):
            raise RuntimeError("RolloutBuffer.get(): the current path is unfinished; "
                               "call finish_path(last_value, terminated) first")
        if len(self) == 0:
            raise RuntimeError("RolloutBuffer.get(): the buffer is empty")
        data = dict(obs=np.stack(self.obs), actions=np.stack(self.actions),
                    log_probs=np.array(self.log_probs), values=np.array(self.values),
                    advantages=np.concatenate(self.advantages),
                    returns=np.concatenate(self.returns))
        self._clear()
        return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in data.items()}


def concat_batches(batches):
    """Join batches from several buffers (e.g. one per Worker) key by key along dimension 0."""
    return {k: torch.cat([b[k] for b in batches]) for k in batches[0]}


# ---------------------------------------------------------------------------------------------
# Loss and update


def ppo_loss(new_log_prob, old_log_prob, advantages, entropy, values, returns,
             clip_range, vf_coef, ent_coef):
    """The PPO loss to minimize, -L^{CLIP+VF+S} (PPO, Schulman et al. 2017, Eq. 9).

    All tensors are (B,). new_log_prob, entropy and values come from the current model (with
    gradients); old_log_prob, advantages and returns are data. Returns (loss, info), info holding
    floats: policy_loss, value_loss, entropy, approx_kl, clip_fraction.
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = torch.exp(log_ratio)  # r_t(theta) = pi(a|s) / pi_old(a|s)
    clipped = torch.clamp(ratio, 1.0 - clip_range, 1.0 + clip_range)
    policy_loss = -torch.min(ratio * advantages, clipped * advantages).mean()  # -L^CLIP (Eq. 7)
    value_loss = F.mse_loss(values, returns)  # L^VF, unclipped (SB3 clip_range_vf=None)
    entropy_mean = entropy.mean()  # S, the entropy bonus
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy_mean
    with torch.no_grad():
        # KL(pi_old || pi) estimator from http://joschu.net/blog/kl-approx.html
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clip_fraction = ((ratio - 1.0).abs() > clip_range).float().mean()
    info = dict(policy_loss=policy_loss.item(), value_loss=value_loss.item(),
                entropy=entropy_mean.item(), approx_kl=approx_kl.item(),
                clip_fraction=clip_fraction.item())
    return loss, info


def explained_variance(y_pred, y_true):
    """1 - Var[y_true - y_pred] / Var[y_true]: 1 is perfect, 0 is no better than the mean,
    NaN if y_true is constant (as in SB3)."""
    var_y = torch.var(y_true)
    return float("nan") if var_y == 0 else (1.0 - torch.var(y_true - y_pred) / var_y).item()


def ppo_update(model, optimizer, batch, *, n_epochs, batch_size, clip_range, vf_coef, ent_coef,
               max_grad_norm, normalize_advantage=True, generator=None, value_norm=None):
    """Run PPO's optimization phase on one batch (PPO, Schulman et al. 2017, Algorithm 1).

    For each of n_epochs, shuffle the batch and take one gradient step per minibatch of
    batch_size samples; the last minibatch may be smaller (as SB3 keeps it). Advantages are
    normalized per minibatch (skipped for a minibatch of one), gradients clipped to a global norm.

    model: any nn.Module with evaluate_actions(obs, actions) -> (log_prob, entropy, value), each
        (B,); log_prob and entropy summed over action dimensions by the model.
    optimizer: a torch optimizer, or a list of them (a model made of modules that keep their own;
        each steps on its parameters' gradients, clipped together).
    batch: dict from RolloutBuffer.get() or concat_batches().
    generator: torch.Generator for the shuffles (None: torch's global RNG).
    value_norm: None, or running statistics of the value targets with update(x) and a call that
        standardizes (MAPPO's ValueNorm, Yu et al. 2022; e.g. maps.RunningNorm): they take in the
        batch's returns first, and the value loss is then taken between the standardized
        predictions and returns. The model's values are in the returns' units (its head predicts
        the standardized return and denormalizes it), so this loss is the head's own.
    Returns diagnostics averaged over minibatches (policy_loss, value_loss, entropy, approx_kl,
    clip_fraction) and explained_variance of the rollout values against the returns. A loss that
    is not finite raises FloatingPointError before any step is taken on it.

    Where the settings come from (MAPS App. A, else the SB3 PPO default the paper leaves open):
        learning rate        0.005   App. A (set on the optimizer)
        batch_size           32      App. A "Batch Size"
        n_steps              64      App. A "Rollout Buffer Size": NOT used. MAPS updates after whole
                                     episodes (App. A "Every 2 Episodes"; train.py's
                                     episodes_per_update), and 2 episodes of up to 50 steps x 3
                                     learners do not fit in 64 transitions (docs/deviations.md,
                                     row 12a). RolloutBuffer and ppo_update take no n_steps:
                                     the caller decides when a batch is full (main's
                                     CartPole demo: SB3's 2048 steps).
        clip_range           0.2     App. A
        gamma                0.99    App. A (used by RolloutBuffer)
        gae_lambda           0.95    SB3 default (used by RolloutBuffer)
        n_epochs             10      SB3 default
        vf_coef              0.5     SB3 default
        ent_coef             0.0     SB3 default
        max_grad_norm        0.5     SB3 default
        normalize_advantage  True    SB3 default
        Adam eps             1e-5    SB3 ActorCriticPolicy sets it when optimizer_kwargs is None
    """
    obs, actions, old_log_probs = batch["obs"], batch["actions"], batch["log_probs"]
    advantages, returns = batch["advantages"], batch["returns"]
    n = len(obs)
    optimizers = optimizer if isinstance(optimizer, (list, tuple)) else [optimizer]
    if value_norm is not None:
        value_norm.update(returns)
    standardized = (lambda x: x) if value_norm is None else value_norm
    sums, n_minibatches = defaultdict(float), 0
    for epoch in range(n_epochs):
        permutation = torch.randperm(n, generator=generator)
        for start in range(0, n, batch_size):
            mb = permutation[start:start + batch_size]  # (b,) indices, b <= batch_size
            mb_adv = advantages[mb]
            if normalize_advantage and len(mb) > 1:
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
            new_log_prob, entropy, values = model.evaluate_actions(obs[mb], actions[mb])
            if not (new_log_prob.shape == entropy.shape == values.shape == mb.shape):
                raise ValueError("evaluate_actions must return three (B,) tensors, got shapes "
                                 f"{[tuple(x.shape) for x in (new_log_prob, entropy, values)]}")
            loss, info = ppo_loss(new_log_prob, old_log_probs[mb], mb_adv, entropy, standardized(values),
                                  standardized(returns[mb]), clip_range, vf_coef, ent_coef)
            if not torch.isfinite(loss):        # stop before a NaN reaches the weights
                raise FloatingPointError(f"the PPO loss is {loss.item()} (epoch {epoch + 1}, minibatch at {start})")
            for opt in optimizers:
                opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), max_grad_norm)
            for opt in optimizers:
                opt.step()
            for key, value in info.items():
                sums[key] += value
            n_minibatches += 1
    stats = {key: value / n_minibatches for key, value in sums.items()}
    stats["explained_variance"] = explained_variance(batch["values"], returns)
    return stats


# ---------------------------------------------------------------------------------------------
# Demonstration: CartPole-v1 with a categorical actor-critic


def mlp(n_in, n_out, hidden=64):
    """n_in -> hidden -> hidden -> n_out with tanh in between (SB3's default MlpPolicy body)."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                         nn.Linear(hidden, n_out))


class ActorCritic(nn.Module):
    """Categorical policy and value function as two separate MLPs."""

    def __init__(self, obs_dim, n_actions):
        super().__init__()
        self.pi, self.v = mlp(obs_dim, n_actions), mlp(obs_dim, 1)

    def value(self, obs):  # (B, obs_dim) -> (B,)
        return self.v(obs).squeeze(-1)

    def evaluate_actions(self, obs, actions):  # (B, obs_dim), (B,) -> three (B,)
        dist = torch.distributions.Categorical(logits=self.pi(obs))
        return dist.log_prob(actions.long()), dist.entropy(), self.value(obs)

    @torch.no_grad()
    def act(self, obs, deterministic=False):
        """One observation (obs_dim,) -> (action, log_prob, value) as Python numbers."""
        obs = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)  # (1, obs_dim)
        dist = torch.distributions.Categorical(logits=self.pi(obs))
        action = dist.probs.argmax(-1) if deterministic else dist.sample()
        return action.item(), dist.log_prob(action).item(), self.value(obs).item()


def evaluate(model, env, n_episodes, seed):
    """Mean undiscounted return of the greedy policy over n_episodes."""
    returns = []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        done, episode_return = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(model.act(obs, deterministic=True)[0])
            episode_return += reward
            done = terminated or truncated
        returns.append(episode_return)
    return float(np.mean(returns))


class Parser(argparse.ArgumentParser):
    """argparse whose errors are one line, `error: <why>`, and exit status 2 (no usage block)."""

    def error(self, message):
        self.exit(2, f"error: {message}\n")


def number(kind, low, high=math.inf, low_open=False):
    """An argparse type: kind(text), finite and in [low, high] (low_open: (low, high])."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {kind.__name__} value: {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {value!r}")
        if not (low < value if low_open else low <= value) or value > high:
            bound = f"{'>' if low_open else '>='} {low:g}" if high == math.inf else \
                f"in {'(' if low_open else '['}{low:g}, {high:.10g}]"
            raise argparse.ArgumentTypeError(f"must be {bound}, got {value!r}")
        return value
    return parse


def main(argv=None):
    """Train and evaluate on CartPole-v1 with SB3's PPO defaults (listed in ppo_update)."""
    import gymnasium as gym  # only the demonstration needs it

    parser = Parser(description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--seed", type=number(int, 0, 2 ** 32 - 1), default=1, help="seeds random, numpy, torch, env")
    parser.add_argument("--total-steps", type=number(int, 1), default=80_000, help="environment steps")
    parser.add_argument("--n-steps", type=number(int, 1), default=2048, help="steps per rollout (SB3)")
    parser.add_argument("--lr", type=number(float, 0.0, 1.0, low_open=True), default=3e-4, help="Adam learning rate (SB3)")
    args = parser.parse_args(argv)
    if args.total_steps < args.n_steps:
        parser.error("--total-steps must be >= --n-steps (one rollout)")

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(args.seed)

    env = gym.make("CartPole-v1")
    model = ActorCritic(env.observation_space.shape[0], env.action_space.n)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.lr, eps=1e-5)
    buffer = RolloutBuffer(gamma=0.99, lam=0.95)

    start_time = time.time()
    obs, _ = env.reset(seed=args.seed)
    episode_return, recent_returns = 0.0, []
    for update in range(1, args.total_steps // args.n_steps + 1):
        for _ in range(args.n_steps):
            action, log_prob, value = model.act(obs)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            buffer.store(obs, action, reward, value, log_prob)
            obs, episode_return = next_obs, episode_return + reward
            if terminated or truncated:  # truncated: time limit, bootstrap with V(s_T)
                last_value = 0.0 if terminated else model.act(obs)[2]
                buffer.finish_path(last_value, terminated=terminated)
                recent_returns.append(episode_return)
                obs, episode_return = env.reset()[0], 0.0
        buffer.finish_path(model.act(obs)[2], terminated=False)  # rollout ends mid-episode
        stats = ppo_update(model, optimizer, buffer.get(), n_epochs=10, batch_size=64,
                           clip_range=0.2, vf_coef=0.5, ent_coef=0.0, max_grad_norm=0.5,
                           generator=generator)
        print(f"update {update:3d}  steps {update * args.n_steps:6d}  "
              f"return {np.mean(recent_returns[-20:]):6.1f}  kl {stats['approx_kl']:.4f}  "
              f"clip {stats['clip_fraction']:.3f}  ev {stats['explained_variance']:.2f}  "
              f"{time.time() - start_time:5.1f}s")
    eval_return = evaluate(model, gym.make("CartPole-v1"), n_episodes=10, seed=10_000 + args.seed)
    print(f"deterministic evaluation over 10 episodes: mean return {eval_return:.1f}")


if __name__ == "__main__":
    main()
