"""Variants of the MAPS networks for the levers and diagnostics (docs/levers.md); not the paper's.

    LeverMaster      maps.Master on `features` observed per vehicle (--route-obs, diagnostic g: 7)
    SquashedMaster   --squash: z = tanh(u), u ~ N(mean, std), SAC-style (an investigation option)
    LeverWorker      maps.Worker on --route-obs's features, with --central-value (lever b: the value
                     network also reads s^M, with value normalization, MAPPO) and --worker-sees-all
                     (diagnostic h: the policy too); its rows carry s^M where a variant reads it
    ThroughProtoPlan --differentiable-proto (lever a): the Workers' PPO loss trains the Master's
                     policy through z
    make_networks    a research run's Master and Worker from its config (a dict); with
                     --master-arch set the Master is research/set_master.py's SetMaster

The Master and Worker variants subclass maps.Master and maps.Worker, overriding the methods they
change, and create the same parameters in the same order, so a variant that is off gives the
paper's networks, bit for bit.
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

import env as E
from maps import Master, RunningNorm, Worker, mlp, worker_obs
from research.routes import observed_features
from research.set_master import SetMaster


class LeverMaster(Master):
    """maps.Master reading `features` per vehicle: features * n_max inputs (7 * 5 = 35 with
    --route-obs), the hidden layers unchanged."""

    output_activation = nn.Tanh     # the policy net's last layer (maps.Master's: z = tanh(.), Eq. 5)

    def __init__(self, n_max=5, proto_dim=4, hidden=(128, 256, 128), log_std_init=0.0, obs_norm=False, features=4):
        nn.Module.__init__(self)    # maps.Master's layers, in its order, on features * n_max inputs
        obs_dim = features * n_max
        self.obs_norm = RunningNorm(obs_dim) if obs_norm else nn.Identity()
        self.policy_net = mlp([obs_dim, *hidden, proto_dim], nn.ReLU, self.output_activation, output_gain=0.01)
        self.value_net = mlp([obs_dim, *hidden, 1], nn.ReLU, output_gain=1.0)
        self.log_std = nn.Parameter(torch.full((proto_dim,), float(log_std_init)))


class SquashedMaster(LeverMaster):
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

    def proto_plan(self, master_obs, action=None):
        """tanh(mean), or z = tanh(u) for a stored action u."""
        return self(master_obs) if action is None else torch.tanh(action)


class LeverWorker(Worker):
    """maps.Worker on `features` per vehicle (--route-obs: 7), whose networks may also read s^M.

    central_value (ours, lever b; MAPPO, Yu et al. 2022): the value network reads [s^{W_i}, s^M],
    4 + d + 4*N_max inputs, and predicts the return standardized by `value_norm`, running
    statistics of the returns it learns (MAPPO's ValueNorm, without PopArt's rescaling of the
    output layer); `value` gives it back in the units of the returns. The policy is unchanged.
    sees_all (ours, diagnostic h; not the paper's method): the policy network (and the value
    network) read [s^{W_i}, z, s^M]: a Worker that sees every vehicle itself, to tell whether the
    decentralized Worker's view bounds generalization.
    reads_master_obs: `observe` appends s^M to every row, -> (k, own_dim + features * n_max) (also
    for ThroughProtoPlan, which recomputes z from it); each network reads the first columns it needs.
    """

    def __init__(self, proto_dim=4, obs_norm=False, features=4, n_max=5, central_value=False, sees_all=False,
                 reads_master_obs=False, hidden=(64, 32, 16, 8)):
        nn.Module.__init__(self)    # maps.Worker's layers, in its order, on the widths below
        self.features, self.own_dim = features, features + proto_dim   # per vehicle; s^{W_i} (Eq. 4)
        self.reads_master_obs = reads_master_obs or central_value or sees_all
        s_m = features * n_max
        self.policy_dim = self.own_dim + s_m * sees_all
        self.value_dim = self.own_dim + s_m * (central_value or sees_all)
        self.obs_norm = RunningNorm(features) if obs_norm else nn.Identity()
        self.policy_net = mlp([self.policy_dim, *hidden, 2], nn.ReLU, output_gain=0.01)
        self.value_net = mlp([self.value_dim, *hidden, 1], nn.ReLU, output_gain=1.0)
        self.value_norm = RunningNorm((), clip=math.inf) if central_value else None

    def observe(self, kinematics, proto_plan, master_obs):
        """maps.worker_obs's rows, with reads_master_obs s^M appended to each."""
        rows = worker_obs(kinematics, proto_plan)
        if not self.reads_master_obs:
            return rows
        s_m = torch.as_tensor(master_obs, dtype=torch.float32).expand(*rows.shape[:-1], -1)
        return torch.cat([rows, s_m], dim=-1)

    def forward(self, obs):
        """Action logits of the rows' first policy_dim columns."""
        return self.policy_net(self.normalized(obs)[..., :self.policy_dim])

    def value(self, obs):
        """V_W(s^{W_i}), or V_W(s^{W_i}, s^M) with central_value, of the rows' first value_dim columns."""
        value = self.value_net(self.normalized(obs)[..., :self.value_dim]).squeeze(-1)
        return value if self.value_norm is None else self.value_norm.denormalize(value)


class ThroughProtoPlan(nn.Module):
    """The Workers as their PPO update sees them with --differentiable-proto (ours, lever a): z is
    recomputed from each row's s^M with gradient, so the Workers' policy loss also trains the
    Master's policy network through z, as differentiable communication does (DIAL, Foerster et
    al. 2016; CommNet, Sukhbaatar et al. 2016). Layer sizes are unchanged.

    Rows are LeverWorker.observe's with s^M: [x, y, vx, vy, z, s^M], z the (sampled) proto-plan the
    Worker acted on. The recomputed z = z + m(s^M) - stop_gradient(m(s^M)), m the Master's mean
    (Master.proto_plan), keeps that value and takes the mean's gradient: for z = m + noise it is
    the reparameterization gradient, and the Worker's log-probabilities, hence PPO's ratio, stay
    those of the data it acted on. Squashed (--squash), the gradient is tanh's at the mean, not at
    the sample. Only the policy reads the recomputed z: the value network reads the stored one, so
    the value loss (on the returns' scale, hundreds squared without --reward-norm) does not reach
    the Master. Master and Worker keep their own optimizers (ppo_update takes both).
    """

    def __init__(self, master, worker):
        super().__init__()
        self.master, self.worker = master, worker

    def evaluate_actions(self, obs, actions):
        """Worker.evaluate_actions, its policy reading z recomputed through the Master. obs (B, 4 +
        d + 4*N_max), actions (B,) -> log_prob, entropy, value, each (B,)."""
        f, start = self.worker.features, self.worker.own_dim        # z is obs[:, f:start], s^M follows
        mean = self.master.proto_plan(obs[:, start:])                # (B, d), with gradient
        z = obs[:, f:start] + (mean - mean.detach())
        dist = self.worker.distribution(torch.cat([obs[:, :f], z, obs[:, start:]], -1))
        return dist.log_prob(actions.long()), dist.entropy(), self.worker.value(obs)


def make_networks(cfg):
    """Master and Worker as a research run's config (a dict, config.json's content) describes
    them: --master-arch set's SetMaster, --route-obs's 7 features per vehicle, --squash,
    --central-value, --worker-sees-all, and rows that carry s^M for --differentiable-proto."""
    features = observed_features(cfg.get("route_obs", False))
    master_settings = dict(proto_dim=cfg["proto_dim"], log_std_init=cfg.get("log_std_init", 0.0),
                           obs_norm=cfg.get("obs_norm", False))
    if cfg.get("master_arch", "concat") == "set":
        master = SetMaster(**master_settings)
    else:
        master_class = SquashedMaster if cfg.get("squash", False) else LeverMaster
        master = master_class(**master_settings, n_max=E.N_MAX, features=features)
    worker = LeverWorker(proto_dim=cfg["proto_dim"], obs_norm=cfg.get("obs_norm", False), features=features,
                         n_max=E.N_MAX, central_value=cfg.get("central_value", False),
                         sees_all=cfg.get("worker_sees_all", False),
                         reads_master_obs=cfg.get("differentiable_proto", False))
    return master, worker
