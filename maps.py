"""The Master and Worker networks of MAPS (MAPS §3.3-3.6, Eqs. 2, 4, 5, 6).

Information flow (MAPS §3.1, Fig. 1 / fig:hierarchical_MARL_framework_figure):

    s^M  = [x_1, y_1, vx_1, vy_1, ..., 0-padding]  (4*N_max,)   Eqs. 2-3
    z    ~ pi_M(s^M)                                (d,)         Eq. 5, one per step
    s^Wi = [x_i, y_i, vx_i, vy_i, z]                (4 + d,)     Eq. 4, one per learner
    a_i  ~ pi_W(s^Wi),  a_i in {DECELERATE, ACCELERATE}          Eq. 6

The Master sees every vehicle; a Worker sees only its own kinematics and z. One `Worker`
instance, i.e. one parameter set theta_W, drives every learner (MAPS §3.6: "All Worker agents share
parameters"); there is no per-learner copy. z reaches the Workers as data: `Master.act` runs under
no_grad and `worker_obs` detaches it, so z is stored in the Worker buffers like any other
observation and no Worker loss ever sends a gradient into the Master. The two modules are trained
by separate PPO updates (Algorithm 1). `proto_plan` is the one rule for which z the Workers get:
the Master's mean, its sampled action while training, or zeros when no Master is used.

`features` (default 4 = [x, y, vx, vy]) is the number of observed features per vehicle; the
input widths follow it (Master features*N_max, Worker features + d), the hidden layers do not.
The research package builds variants of these networks on top of them (research/networks.py).

Weight init (the paper is silent; its library is Stable-Baselines3): SB3's `ortho_init=True`,
i.e. orthogonal weights with gain sqrt(2) on hidden layers, 0.01 on the policy output and 1 on the
value output, and zero biases.

This module imports only torch, so it can be copied out alone. `python maps.py` prints both
networks and their parameter counts.
"""

import math

import torch
import torch.nn as nn
from torch.distributions import Categorical, Normal

# The Worker's two logits are these actions (MAPS §3.4.2: A_W = {accelerate, decelerate},
# +-5 m/s on the target speed, no "maintain"). env.py uses the same indices.
DECELERATE = 0
ACCELERATE = 1


def mlp(sizes, activation, output_activation=None, output_gain=1.0):
    """Linear layers of widths `sizes` with `activation` between them, SB3 orthogonal init.

    Hidden layers get gain sqrt(2), the last layer `output_gain`; all biases are zero
    (SB3 ActorCriticPolicy with ortho_init=True).
    """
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
    """Running mean and variance of an input, to standardize it (ours: docs/deviations.md).

    Not in the paper: the recipe's observation normalization (train.py --obs-norm). As SB3's
    VecNormalize: (x - mean) / sqrt(var + eps), clipped to +-clip. The statistics are buffers, so they travel with the network's state_dict; they change only when `update` is
    called (the trainer calls it after each PPO update, so acting and learning on one batch use
    the same statistics).
    """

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

    Policy and value are separate MLPs 4*N_max -> 128 -> 256 -> 128 -> {d, 1}. The policy ends
    in tanh, so its output lies in (-1, 1)^d as Eq. 5 requires.

    z as a PPO action: the tanh output is the *mean* of a diagonal Gaussian whose log-std is a
    learned, state-independent parameter `log_std` (init 0, i.e. std 1: SB3's log_std_init=0.0).
    During training the Workers receive the sample z = mean + std * eps, which is *not* squashed
    again (SB3's DiagGaussianDistribution without squash_output; the paper's A_M = R^d has no bound
    to clip to), so a sampled z can leave (-1, 1). The deterministic z (evaluation, Eq. 9 /
    eq:proto_trained) is the tanh mean itself and lies in (-1, 1)^d (in float32 only up to
    rounding: tanh(x) is exactly +-1 once |x| > ~9.1). The mean is never passed through atanh,
    so a saturated tanh does no numerical harm to log_prob.

    Assumption (ours, docs/deviations.md): the paper names ReLU only for the Workers and no
    hidden activation for the Master. We use ReLU here too, for consistency with the stated Worker
    activation, rather than SB3's MlpPolicy default (tanh).
    """

    output_activation = nn.Tanh     # z = tanh(.) of the policy net (Eq. 5)

    def __init__(self, n_max=5, proto_dim=4, hidden=(128, 256, 128), log_std_init=0.0, obs_norm=False, features=4):
        super().__init__()
        self.obs_dim = obs_dim = features * n_max  # Eq. 2, zero-padded to N_max vehicles (Eq. 3)
        self.obs_norm = RunningNorm(obs_dim) if obs_norm else nn.Identity()
        self.policy_net = mlp([obs_dim, *hidden, proto_dim], nn.ReLU, self.output_activation, output_gain=0.01)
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

    def to_proto_plan(self, action):
        """The z the Workers receive for a stored Master action: the action itself."""
        return action

    def value(self, master_obs):
        """V_M(s^M). (B, 4*n_max) -> (B,)."""
        return self.value_net(self.obs_norm(master_obs)).squeeze(-1)

    @torch.no_grad()
    def act(self, master_obs, deterministic=False, generator=None):
        """Pick a proto-plan for rollout or evaluation: returns (action, log_prob, value).

        The action is z itself (to_proto_plan gives the z it stands for). deterministic=True
        gives the mean (Eq. 9); otherwise it is sampled with `generator` (a torch.Generator: train.py
        gives each episode its own; None: torch's global RNG, the draws of Normal.sample()).
        log_prob is summed over the d dims. Shapes: (B, d), (B,), (B,).
        """
        dist = self.distribution(master_obs)
        action = dist.mean if deterministic else row_draws(torch.normal, generator, dist.mean, dist.stddev)
        return action, self.log_prob(dist, action), self.value(master_obs)

    def evaluate_actions(self, master_obs, actions):
        """Log-prob, entropy and value of stored proto-plans, with gradients (for ppo_update).

        master_obs (B, 4*n_max), actions (B, d) -> log_prob (B,), entropy (B,), value (B,).
        """
        dist = self.distribution(master_obs)
        return self.log_prob(dist, actions), dist.entropy().sum(-1), self.value(master_obs)


def proto_plan(master, master_obs, use_master=True, action=None):
    """The proto-plan z the Workers read at s^M (MAPS §3.4.1, Eq. 5): the one rule for every caller.

    Without `action`, the Master's mean, tanh(.) of its policy net (Eq. 9 / eq:proto_trained:
    evaluation, and the bootstrap of V at a time limit); with a sampled Master `action` (training),
    the z that action stands for (Master.to_proto_plan). use_master=False gives zeros of the same
    shape: the no-Master control (train.py --no-master), where the Workers never see a z, and
    Eq. 11 / eq:proto_zero at evaluation. Keeps the Master's graph (research/imitate.py fits through it).
    (B, 4*n_max) -> (B, d), or (d,).
    """
    z = master(master_obs) if action is None else master.to_proto_plan(action)
    return z if use_master else torch.zeros_like(z)


def worker_obs(kinematics, proto_plan, master_obs=None):
    """Build each learner's Worker state s^{W_i} = [x_i, y_i, vx_i, vy_i, z] (MAPS §3.3.2, Eq. 4).

    kinematics (k, 4) for k learners, proto_plan (d,) broadcast to every row -> (k, 4 + d).
    A batch of proto-plans (k, d) is concatenated row by row. z is detached: it is data to the
    Worker (see the module docstring). With master_obs s^M (4*N_max,), it is appended to every
    row, -> (k, 4 + d + 4*N_max), for a Worker that reads it (`reads_master_obs`); the Worker's
    policy reads the first 4 + d.
    """
    kinematics = torch.as_tensor(kinematics, dtype=torch.float32)
    z = torch.as_tensor(proto_plan, dtype=torch.float32).detach()
    z = z.expand(*kinematics.shape[:-1], z.shape[-1])  # (d,) -> (k, d)
    if master_obs is None:
        return torch.cat([kinematics, z], dim=-1)  # (k, 4 + d)
    s_m = torch.as_tensor(master_obs, dtype=torch.float32).expand(*kinematics.shape[:-1], -1)  # (k, 4*N_max)
    return torch.cat([kinematics, z, s_m], dim=-1)  # (k, 4 + d + 4*N_max)


class Worker(nn.Module):
    """Decentralized Worker: s^{W_i} -> accelerate/decelerate (MAPS §3.4.2, §3.6, Eq. 6).

    Separate policy and value networks, (4 + d) -> 64 -> 32 -> 16 -> 8 -> {2 logits, 1}, ReLU.
    Softmax over the logits is the categorical policy of Eq. 6; index DECELERATE = 0,
    ACCELERATE = 1. One instance serves all learners (parameter sharing, MAPS §3.6): pass their
    states as one (k, 4 + d) batch. With obs_norm the kinematics (not z) are standardized.
    Rows may be wider (worker_obs(..., master_obs)): the networks read their first columns.
    """

    worker_obs = staticmethod(worker_obs)
    reads_master_obs = False     # its rows carry only s^{W_i} (Eq. 4)

    def __init__(self, proto_dim=4, hidden=(64, 32, 16, 8), obs_norm=False, features=4):
        super().__init__()
        self.features = features               # per vehicle: [x, y, vx, vy]
        self.own_dim = features + proto_dim     # Eq. 4; 8 for d = 4 (App. A: Agent State Input Size)
        self.policy_dim, self.value_dim = self.input_dims()
        self.obs_norm = RunningNorm(features) if obs_norm else nn.Identity()
        self.policy_net = mlp([self.policy_dim, *hidden, 2], nn.ReLU, output_gain=0.01)
        self.value_net = mlp([self.value_dim, *hidden, 1], nn.ReLU, output_gain=1.0)

    def input_dims(self):
        """The columns the policy and the value network read: s^{W_i}, 4 + d each (Eq. 4)."""
        return self.own_dim, self.own_dim

    def normalized(self, obs):
        """s^W with its kinematics standardized (identity without obs_norm)."""
        f = self.features
        return torch.cat([self.obs_norm(obs[..., :f]), obs[..., f:]], -1)

    def forward(self, obs):
        """Action logits. (B, 4 + d) -> (B, 2); wider rows: their first 4 + d columns."""
        return self.policy_net(self.normalized(obs)[..., :self.policy_dim])

    def distribution(self, obs):
        """Categorical over {DECELERATE, ACCELERATE}, softmax of the logits (Eq. 6)."""
        return Categorical(logits=self(obs))

    def value(self, obs):
        """V_W(s^{W_i}). (B, 4 + d) -> (B,)."""
        return self.value_net(self.normalized(obs)[..., :self.value_dim]).squeeze(-1)

    @torch.no_grad()
    def act(self, obs, deterministic=False, generator=None):
        """Pick actions: returns (action (B,) long, log_prob (B,), value (B,)).

        deterministic=True takes the argmax of the logits (evaluation, MAPS §4.2.4); otherwise
        each row is sampled from its softmax with `generator` (as Master.act; None: torch's global
        RNG, the draws of Categorical.sample()).
        """
        dist = self.distribution(obs)
        if deterministic:
            action = dist.logits.argmax(-1)
        else:
            draw = lambda probs, generator: torch.multinomial(probs.reshape(-1, 2), 1, True, generator=generator)
            action = row_draws(draw, generator, dist.probs).reshape(dist.batch_shape)
        return action, dist.log_prob(action), self.value(obs)

    def evaluate_actions(self, obs, actions):
        """Log-prob, entropy and value of stored actions, with gradients (for ppo_update).

        obs (B, 4 + d), actions (B,) long -> log_prob (B,), entropy (B,), value (B,).
        """
        dist = self.distribution(obs)
        return dist.log_prob(actions.long()), dist.entropy(), self.value(obs)


if __name__ == "__main__":
    master, worker = Master(), Worker()
    for name, net in [("Master", master), ("Worker (shared by all learners)", worker)]:
        print(f"{name}: {sum(p.numel() for p in net.parameters()):,} parameters\n{net}\n")
