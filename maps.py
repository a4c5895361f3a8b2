"""The Master and Worker networks of MAPS (MAPS §3.3-3.6, Eqs. 2, 4, 5, 6).

Information flow (MAPS §3.1, Fig. 1 / fig:hierarchical_MARL_framework_figure):

    s^M  = [x_1, y_1, vx_1, vy_1, ..., 0-padding]  (4*N_max,)   Eqs. 2-3
    z    ~ pi_M(s^M)                                (d,)         Eq. 5, one per step
    s^Wi = [x_i, y_i, vx_i, vy_i, z]                (4 + d,)     Eq. 4, one per learner
    a_i  ~ pi_W(s^Wi),  a_i in {DECELERATE, ACCELERATE}          Eq. 6

The Master sees every vehicle; a Worker only its own kinematics and z. One `Worker` instance (one
theta_W) drives every learner (MAPS §3.6: "All Worker agents share parameters"). z reaches the
Workers as data: `Master.act` runs under no_grad and `worker_obs` detaches it, so z is stored in
the Worker buffers like any other observation and no Worker loss sends a gradient into the Master;
the two modules have separate PPO updates (Algorithm 1). `proto_plan` is the one rule for the z
the Workers get: the Master's mean, its sampled action while training, or zeros without a Master.

Weight init (the paper is silent; its library is Stable-Baselines3): SB3's `ortho_init=True`,
orthogonal weights with gain sqrt(2) on hidden layers, 0.01 on the policy output and 1 on the
value output, zero biases. This module imports only torch, so it can be copied out alone;
`python maps.py` prints both networks and their parameter counts.
"""

import math

import torch
import torch.nn as nn
from torch.distributions import Categorical, Normal

# The Worker's two logits (MAPS §3.4.2: A_W = {accelerate, decelerate}, +-5 m/s, no "maintain"), as in env.py.
DECELERATE, ACCELERATE = 0, 1


def mlp(sizes, activation, output_activation=None, output_gain=1.0):
    """Linear layers of widths `sizes`, `activation` between them; SB3's orthogonal init (above),
    the last layer's gain `output_gain`."""
    layers = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        last = i == len(sizes) - 2
        linear = nn.Linear(n_in, n_out)
        nn.init.orthogonal_(linear.weight, gain=output_gain if last else math.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        act = output_activation if last else activation
        if act is not None:
            layers.append(act())
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean and variance of an input, to standardize it: not in the paper, the recipe's
    observation normalization (train.py --obs-norm; docs/deviations.md), as SB3's VecNormalize:
    (x - mean) / sqrt(var + eps), clipped to +-clip. The statistics are buffers (in the
    state_dict) and change only when `update` is called."""

    def __init__(self, size, clip=10.0, eps=1e-8):
        super().__init__()
        self.clip, self.eps = clip, eps
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("var", torch.ones(size))
        self.register_buffer("count", torch.tensor(1e-4))

    def denormalize(self, x):
        """The inverse of the standardization (unclipped): x * sqrt(var + eps) + mean."""
        return x * torch.sqrt(self.var + self.eps) + self.mean

    @torch.no_grad()
    def update(self, x):
        """Merge the mean and variance of a batch x (N, size) (Chan et al.'s parallel algorithm)."""
        n, mean, var = x.shape[0], x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = mean - self.mean
        self.var.copy_((self.var * self.count + var * n + delta ** 2 * self.count * n / total) / total)
        self.mean.add_(delta * n / total)
        self.count.copy_(total)

    def forward(self, x):
        return ((x - self.mean) / torch.sqrt(self.var + self.eps)).clamp(-self.clip, self.clip)


def row_draws(draw, generator, *tensors):
    """draw(*tensors, generator=generator); with a list of generators, one per row of the tensors
    (the episodes of a lockstep, train.run_episodes), each row drawn from its own, as if alone."""
    if not isinstance(generator, list):
        return draw(*tensors, generator=generator)
    return torch.stack([draw(*row, generator=g) for *row, g in zip(*tensors, generator)])


class Master(nn.Module):
    """Centralized Master: global state s^M -> proto-plan z (MAPS §3.4.1, §3.6, Eq. 5).

    Policy and value are separate MLPs 4*N_max -> 128 -> 256 -> 128 -> {d, 1}; the policy ends in
    tanh, so its output lies in (-1, 1)^d (Eq. 5). As a PPO action, z is drawn from a diagonal
    Gaussian around that tanh mean with a learned, state-independent `log_std` (init 0: SB3's
    log_std_init=0.0). The sample is not squashed again (SB3's DiagGaussianDistribution; the
    paper's A_M = R^d has no bound), so a sampled z can leave (-1, 1); the deterministic z
    (evaluation, Eq. 9) is the tanh mean itself (in float32 only |z| <= 1 holds: tanh(x) rounds
    to +-1 once |x| > ~9.1). No atanh is taken, so a saturated tanh does log_prob no harm.

    Assumption (ours, docs/deviations.md): the paper names no hidden activation for the Master; we
    use ReLU, as it states for the Workers, rather than SB3's MlpPolicy default (tanh).
    """

    def __init__(self, n_max=5, proto_dim=4, hidden=(128, 256, 128), log_std_init=0.0, obs_norm=False):
        super().__init__()
        obs_dim = 4 * n_max  # Eq. 2, zero-padded to N_max vehicles (Eq. 3)
        self.obs_norm = RunningNorm(obs_dim) if obs_norm else nn.Identity()
        self.policy_net = mlp([obs_dim, *hidden, proto_dim], nn.ReLU, nn.Tanh, output_gain=0.01)  # z = tanh(.), Eq. 5
        self.value_net = mlp([obs_dim, *hidden, 1], nn.ReLU, output_gain=1.0)
        self.log_std = nn.Parameter(torch.full((proto_dim,), float(log_std_init)))

    def forward(self, master_obs):
        """Deterministic proto-plan, tanh-bounded (Eq. 5). (B, 4*n_max) -> (B, d), or (d,)."""
        return self.policy_net(self.obs_norm(master_obs))

    def distribution(self, master_obs):
        """Diagonal Gaussian N(tanh mean, exp(log_std)^2) over z."""
        mean = self.policy_net(self.obs_norm(master_obs))  # (B, d)
        return Normal(mean, self.log_std.exp().expand_as(mean))

    def log_prob(self, dist, action):
        """log pi(action | s^M), summed over the d dimensions."""
        return dist.log_prob(action).sum(-1)

    def proto_plan(self, master_obs, action=None):
        """The z the Workers read (Eq. 5): the tanh mean (Eq. 9), or a sampled `action` itself."""
        return self(master_obs) if action is None else action

    def value(self, master_obs):
        """V_M(s^M). (B, 4*n_max) -> (B,)."""
        return self.value_net(self.obs_norm(master_obs)).squeeze(-1)

    @torch.no_grad()
    def act(self, master_obs, deterministic=False, generator=None):
        """(action z (B, d), log_prob (B,), value (B,)): the mean (Eq. 9) if deterministic, else sampled
        with `generator` (a torch.Generator, a list of them, one per row, or None: torch's global RNG)."""
        dist = self.distribution(master_obs)
        action = dist.mean if deterministic else row_draws(torch.normal, generator, dist.mean, dist.stddev)
        return action, self.log_prob(dist, action), self.value(master_obs)

    def evaluate_actions(self, master_obs, actions):
        """Log-prob, entropy and value (each (B,)) of stored proto-plans (B, d), with gradients."""
        dist = self.distribution(master_obs)
        return self.log_prob(dist, actions), dist.entropy().sum(-1), self.value(master_obs)


def proto_plan(master, master_obs, use_master=True, action=None):
    """The z the Workers read at s^M: Master.proto_plan, or zeros without a Master (use_master=False:
    train.py --no-master, and Eq. 11 at evaluation). Keeps the Master's graph."""
    z = master.proto_plan(master_obs, action)
    return z if use_master else torch.zeros_like(z)


def worker_obs(kinematics, proto_plan):
    """s^{W_i} = [x_i, y_i, vx_i, vy_i, z] (Eq. 4): kinematics (k, 4), z (d,) broadcast to every
    row or (k, d) row by row -> (k, 4 + d). z is detached: data to the Worker."""
    kinematics = torch.as_tensor(kinematics, dtype=torch.float32)
    z = torch.as_tensor(proto_plan, dtype=torch.float32).detach()
    return torch.cat([kinematics, z.expand(*kinematics.shape[:-1], z.shape[-1])], dim=-1)


class Worker(nn.Module):
    """Decentralized Worker: s^{W_i} -> accelerate/decelerate (MAPS §3.4.2, §3.6, Eq. 6).

    Separate policy and value networks, (4 + d) -> 64 -> 32 -> 16 -> 8 -> {2 logits, 1}, ReLU; the
    softmax of the logits is Eq. 6's policy over DECELERATE = 0, ACCELERATE = 1. One instance serves
    all learners (parameter sharing, §3.6): their states as one (k, 4 + d) batch. With obs_norm
    the kinematics (not z) are standardized.
    """

    features = 4     # [x, y, vx, vy], the kinematics that lead s^{W_i}

    def __init__(self, proto_dim=4, hidden=(64, 32, 16, 8), obs_norm=False):
        super().__init__()
        own_dim = self.features + proto_dim     # Eq. 4; 8 for d = 4 (App. A: Agent State Input Size)
        self.obs_norm = RunningNorm(self.features) if obs_norm else nn.Identity()
        self.policy_net = mlp([own_dim, *hidden, 2], nn.ReLU, output_gain=0.01)
        self.value_net = mlp([own_dim, *hidden, 1], nn.ReLU, output_gain=1.0)

    def observe(self, kinematics, proto_plan, master_obs):
        """The learners' rows s^{W_i} (Eq. 4, worker_obs); a Worker never reads s^M."""
        return worker_obs(kinematics, proto_plan)

    def normalized(self, obs):
        """s^W with its kinematics standardized (identity without obs_norm)."""
        return torch.cat([self.obs_norm(obs[..., :self.features]), obs[..., self.features:]], -1)

    def forward(self, obs):
        """Action logits. (B, 4 + d) -> (B, 2)."""
        return self.policy_net(self.normalized(obs))

    def distribution(self, obs):
        """Categorical over {DECELERATE, ACCELERATE}, softmax of the logits (Eq. 6)."""
        return Categorical(logits=self(obs))

    def value(self, obs):
        """V_W(s^{W_i}). (B, 4 + d) -> (B,)."""
        return self.value_net(self.normalized(obs)).squeeze(-1)

    @torch.no_grad()
    def act(self, obs, deterministic=False, generator=None):
        """(action (B,) long, log_prob (B,), value (B,)): the argmax of the logits if deterministic
        (evaluation, MAPS §4.2.4), else a draw from their softmax with `generator` (as Master.act)."""
        dist = self.distribution(obs)
        if deterministic:
            action = dist.logits.argmax(-1)
        else:
            draw = lambda probs, generator: torch.multinomial(probs.reshape(-1, 2), 1, True, generator=generator)
            action = row_draws(draw, generator, dist.probs).reshape(dist.batch_shape)
        return action, dist.log_prob(action), self.value(obs)

    def evaluate_actions(self, obs, actions):
        """Log-prob, entropy and value (each (B,)) of stored actions (B,), with gradients."""
        dist = self.distribution(obs)
        return dist.log_prob(actions.long()), dist.entropy(), self.value(obs)


if __name__ == "__main__":
    master, worker = Master(), Worker()
    for name, net in [("Master", master), ("Worker (shared by all learners)", worker)]:
        print(f"{name}: {sum(p.numel() for p in net.parameters()):,} parameters\n{net}\n")
