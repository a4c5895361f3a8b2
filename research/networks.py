"""Variants of the MAPS networks for the levers and diagnostics (docs/levers.md); not the paper's.

    SquashedMaster   --squash: z = tanh(u), u ~ N(mean, std), SAC-style (an investigation option)
    LeverWorker      --central-value (lever b: the value network also reads s^M, with value
                     normalization, MAPPO) and --worker-sees-all (diagnostic h: the policy too)
    ThroughProtoPlan --differentiable-proto (lever a): the Workers' PPO loss trains the Master's
                     policy through z
    make_networks    a research run's Master and Worker from its config (a dict)

Each builds on maps.Master and maps.Worker and creates the same parameters in the same order, so
a variant that is off gives the paper's networks, bit for bit.
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

import env as E
from maps import Master, RunningNorm, Worker, proto_plan


class SquashedMaster(Master):
    """The Gaussian is over the pre-tanh u and z = tanh(u), SAC-style (SB3's
    SquashedDiagGaussianDistribution), so sampled z stay in (-1, 1) too (ours, --squash). The
    stored action is u; the entropy is the pre-tanh Gaussian's (the squashed one has no closed
    form)."""

    output_activation = None

    def forward(self, master_obs):
        return torch.tanh(super().forward(master_obs))

    def log_prob(self, dist, action):
        """The change of variables subtracts log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)),
        the form that stays finite where tanh(u) rounds to +-1."""
        return (dist.log_prob(action) - 2 * (math.log(2) - action - F.softplus(-2 * action))).sum(-1)

    def to_proto_plan(self, action):
        return torch.tanh(action)


class LeverWorker(Worker):
    """A Worker whose networks may also read s^M (rows from worker_obs(..., master_obs)).

    central_value (ours, lever b; MAPPO, Yu et al. 2022): the value network reads [s^{W_i}, s^M],
    4 + d + 4*N_max inputs, and predicts the return standardized by `value_norm`, running
    statistics of the returns it learns (MAPPO's ValueNorm, without PopArt's rescaling of the
    output layer); `value` gives it back in the units of the returns. The policy is unchanged.
    sees_all (ours, diagnostic h; not the paper's method): the policy network (and the value
    network) read [s^{W_i}, z, s^M]: a Worker that sees every vehicle itself, to tell whether the
    decentralized Worker's view bounds generalization.
    reads_master_obs: the rows carry s^M (also for ThroughProtoPlan, which recomputes z from it).
    """

    def __init__(self, proto_dim=4, obs_norm=False, features=4, n_max=5, central_value=False, sees_all=False,
                 reads_master_obs=False, hidden=(64, 32, 16, 8)):
        self.master_obs_dim = features * n_max     # read by input_dims, within Worker.__init__
        self.central_value, self.sees_all = central_value, sees_all
        super().__init__(proto_dim=proto_dim, hidden=hidden, obs_norm=obs_norm, features=features)
        self.reads_master_obs = reads_master_obs or central_value or sees_all
        self.value_norm = RunningNorm((), clip=math.inf) if central_value else None

    def input_dims(self):
        extra = self.master_obs_dim
        return self.own_dim + extra * self.sees_all, self.own_dim + extra * (self.central_value or self.sees_all)

    def value(self, obs):
        """V_W(s^{W_i}), or V_W(s^{W_i}, s^M) with central_value. (B, value_dim) -> (B,)."""
        value = super().value(obs)
        return value if self.value_norm is None else self.value_norm.denormalize(value)


class ThroughProtoPlan(nn.Module):
    """The Workers as their PPO update sees them with --differentiable-proto (ours, lever a): z is
    recomputed from each row's s^M with gradient, so the Workers' policy loss also trains the
    Master's policy network through z, as differentiable communication does (DIAL, Foerster et
    al. 2016; CommNet, Sukhbaatar et al. 2016). Layer sizes are unchanged.

    Rows are worker_obs(kinematics, z, master_obs): [x, y, vx, vy, z, s^M, ...], z the (sampled)
    proto-plan the Worker acted on. The recomputed z = z + m(s^M) - stop_gradient(m(s^M)), m the
    Master's mean (proto_plan), keeps that value and takes the mean's gradient: for z = m + noise
    it is the reparameterization gradient, and the Worker's log-probabilities, hence PPO's ratio,
    stay those of the data it acted on. Squashed (--squash), the gradient is tanh's at the mean,
    not at the sample. Only the policy reads the recomputed z: the value network reads the stored
    one, so the value loss (on the returns' scale, hundreds squared without --reward-norm) does not
    reach the Master. Master and Worker keep their own optimizers (ppo_update takes both).
    """

    def __init__(self, master, worker):
        super().__init__()
        self.master, self.worker = master, worker

    def evaluate_actions(self, obs, actions):
        """Worker.evaluate_actions, its policy reading z recomputed through the Master. obs (B, 4 +
        d + 4*N_max), actions (B,) -> log_prob, entropy, value, each (B,)."""
        f, start = self.worker.features, self.worker.own_dim        # z is obs[:, f:start], s^M follows
        mean = proto_plan(self.master, obs[:, start:start + self.master.obs_dim])   # (B, d), with gradient
        z = obs[:, f:start] + (mean - mean.detach())
        dist = self.worker.distribution(torch.cat([obs[:, :f], z, obs[:, start:]], -1))
        return dist.log_prob(actions.long()), dist.entropy(), self.worker.value(obs)


def make_networks(cfg):
    """Master and Worker as a research run's config (a dict, config.json's content) describes
    them: --route-obs's 7 features per vehicle, --squash, --central-value, --worker-sees-all, and
    rows that carry s^M for --differentiable-proto."""
    features = E.observed_features(cfg.get("route_obs", False))
    master_class = SquashedMaster if cfg.get("squash", False) else Master
    master = master_class(n_max=E.N_MAX, proto_dim=cfg["proto_dim"], log_std_init=cfg.get("log_std_init", 0.0),
                          obs_norm=cfg.get("obs_norm", False), features=features)
    worker = LeverWorker(proto_dim=cfg["proto_dim"], obs_norm=cfg.get("obs_norm", False), features=features,
                         n_max=E.N_MAX, central_value=cfg.get("central_value", False),
                         sees_all=cfg.get("worker_sees_all", False),
                         reads_master_obs=cfg.get("differentiable_proto", False))
    return master, worker
