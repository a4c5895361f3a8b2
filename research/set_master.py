"""A set (attention) Master: the proto-plan z from the vehicles as an unordered set of tokens
(ours, beyond the paper: MAPS §5.4, "Fleet size", suggests permutation-invariant input processing
for the Master, whose fixed concatenation of 4 * N_max features (Eq. 2) caps the fleet).

    python -m research.train --master-arch set       # train it (the paper's Master: --master-arch concat)
    python -m research.set_master                    # its layers and parameter count beside maps.Master's

Tokens. SetEnv and SetVectorEnv are env.py's and vector_env.py's envs whose s^M slots carry
N_TOKEN_FEATURES = 10 features a vehicle, in Eq. 2's slot order with Eq. 3's zero padding, one
slot for every vehicle of their largest scenario (most_vehicles: no N_max cap):

    [x, y, vx, vy, learner, N, E, S, W, present]      kinematics as env.py scales them, 1 if a
                                                      Worker drives it, its approach one-hot, 1 if on the road

`present` is the only thing that says a slot is padding: a vehicle at the centre (0, 0) standing
still is a vehicle. The Workers' own states stay the paper's [x, y, vx, vy] (Eq. 4).

Network (SetMaster). Every slot's token [x, y, vx, vy, learner, N, E, S, W] goes through
one shared embedding MLP (9 -> 64 -> 64, ReLU); the tokens, with one learned "empty" token,
meet in one self-attention block (2 heads, 64 features, residual and LayerNorm: Set
Transformer's SAB, Lee et al. 2019, without its feed-forward sublayer; the vehicles' social
attention of Leurent & Mercat 2019), absent slots masked out of every key (key_padding_mask).
Two learned queries pool the result (Set Transformer's PMA): the policy's into z = tanh(64 -> 64 ->
d) (Eq. 5), the value's into V_M = 64 -> 64 -> 1. z is a diagonal Gaussian around that tanh mean
with a learned, state-independent log-std, as maps.Master's. The embedding and self-attention are
the policy's and the value's trunk (both losses train it); each pools with its own query. Nothing
reads a slot's position, so z and V_M do not depend on the vehicles' order, and a masked slot's
features are replaced by zeros before the embedding reads them, so they change nothing.

Deviations from the paper's Master (MAPS §3.3.1, §3.6), for docs/deviations.md:
  - s^M has 10 features a vehicle, not 4 (SetEnv): presence, because padding must be told from a
    vehicle; the approach, because the set discards Eq. 2's N, E, S, W slot order that carried
    it; the learner flag, which the paper's Master does not see at all (with --learners 5, the
    zero-shot test of §5.3, every token reads 1, which 3-learner training never shows).
  - Embedding, self-attention and attention pooling replace the two 128-256-128 MLPs: 63,689
    parameters for d = 4, maps.Master 137,865 (python -m research.set_master).
  - Policy and value share the embedding and self-attention (maps.Master: separate networks).
  - A learned empty token is always attended to: a state with no vehicle on the road (the last
    s^M of an episode) would otherwise leave a softmax over no keys (NaN).
  - --obs-norm standardizes the kinematics with one set of running statistics for every present
    vehicle (TokenNorm), not per slot, which would depend on the order; the flags are not scaled.
  - No N_max: SetEnv's s^M holds every vehicle of the largest scenario it is given (at least 5,
    so that the 72 read as the paper's 5 slots), and no weight depends on how many slots there
    are: a Master trained on 5 vehicles reads 8.
"""
import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
from torch.distributions import Normal

import env as E
import vector_env as V
from maps import Master, RunningNorm, mlp

N_TOKEN_FEATURES = E.N_KINEMATICS + 1 + len(E.APPROACHES) + 1    # 10: kinematics, learner, approach, present
PRESENT = N_TOKEN_FEATURES - 1                                     # the presence flag's column, the last


# --- the tokens: s^M with presence, learner flag and approach ----------------------------------------
def most_vehicles(scenarios):
    """The s^M slots of a set Master's env: as many as the largest scenario has vehicles, at least
    env.N_MAX (the paper's 5)."""
    return max([E.N_MAX] + [len(s.vehicles) for s in scenarios])


class SetEnv(E.IntersectionEnv):
    """env.IntersectionEnv whose s^M slots carry each vehicle's token, one slot for each vehicle
    (module docstring); the Workers read their kinematics alone, as in the paper."""
    features = N_TOKEN_FEATURES

    def master_slots(self, scenarios):
        return most_vehicles(scenarios)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.observation_space["workers"] = gym.spaces.Box(-np.inf, np.inf, (self.n_learners, E.N_KINEMATICS),
                                                           np.float32)

    def features_of(self, car):
        approach = [float(car.approach == a) for a in E.APPROACHES]
        return super().features_of(car) + [float(car.learner), *approach, 1.0]

    def _observe(self):
        obs = super()._observe()
        return {"master": obs["master"], "workers": obs["workers"][:, :E.N_KINEMATICS]}


class SetVectorEnv(V.VectorIntersectionEnv):
    """vector_env.VectorIntersectionEnv observing the tokens, as SetEnv does."""
    features = N_TOKEN_FEATURES

    def master_slots(self, scenarios):
        return most_vehicles(scenarios)

    def _features(self):
        approach = self.lane[..., None] // (3 * len(E.TURNS)) == np.arange(len(E.APPROACHES))   # (B, slots, 4)
        return np.concatenate([super()._features(), self.learner[..., None], approach,
                               np.ones_like(self.x)[..., None]], -1)   # padding's zeros come from _observe

    def _observe(self):
        obs = super()._observe()
        return {"master": obs["master"], "workers": obs["workers"][..., :E.N_KINEMATICS]}


ENVS = (SetEnv, SetVectorEnv)    # the pair, as vector_env.lockstep and check_against_highway take it


# --- the network -------------------------------------------------------------------------------------
class TokenNorm(RunningNorm):
    """RunningNorm of the kinematics with one set of statistics for every vehicle (the order stays
    irrelevant), learned from the present ones only; the flags pass unscaled. Takes and gives s^M
    flat, (..., slots * N_TOKEN_FEATURES), as Trainer.update hands it over."""

    def __init__(self):
        super().__init__(E.N_KINEMATICS)

    @torch.no_grad()
    def update(self, master_obs):
        tokens = master_obs.reshape(-1, N_TOKEN_FEATURES)
        present = tokens[tokens[:, PRESENT] > 0.5, :E.N_KINEMATICS]
        if len(present):
            super().update(present)

    def forward(self, master_obs):
        tokens = master_obs.unflatten(-1, (-1, N_TOKEN_FEATURES))
        kinematics = super().forward(tokens[..., :E.N_KINEMATICS])
        return torch.cat([kinematics, tokens[..., E.N_KINEMATICS:]], -1).flatten(-2)


class Pooling(nn.Module):
    """Pooling by multihead attention (Set Transformer's PMA, Lee et al. 2019): a learned query
    attends over the tokens that are not masked. (B, T, W), (B, T) -> (B, W)."""

    def __init__(self, width, heads):
        super().__init__()
        self.query = nn.Parameter(nn.init.xavier_uniform_(torch.empty(1, 1, width)))
        self.attention = nn.MultiheadAttention(width, heads, batch_first=True)

    def forward(self, tokens, absent):
        query = self.query.expand(len(tokens), -1, -1)
        pooled, _ = self.attention(query, tokens, tokens, key_padding_mask=absent, need_weights=False)
        return self.query[0] + pooled.squeeze(1)                # residual on the query, as PMA's MAB


class SetMaster(Master):
    """maps.Master's interface (act, value, evaluate_actions, proto_plan, log_std, obs_norm) on
    SetEnv's s^M, (B, slots * 10) or (slots * 10,) for any number of slots, read as a set of
    tokens (module docstring)."""

    def __init__(self, proto_dim=4, width=64, heads=2, log_std_init=0.0, obs_norm=False):
        nn.Module.__init__(self)
        self.obs_norm = TokenNorm() if obs_norm else nn.Identity()
        self.embed = mlp([PRESENT, width, width], nn.ReLU, nn.ReLU)            # one MLP for every vehicle
        self.empty = nn.Parameter(torch.randn(1, 1, width))                     # always attended to
        self.attention = nn.MultiheadAttention(width, heads, batch_first=True)
        self.norm = nn.LayerNorm(width)
        self.policy_pool, self.value_pool = Pooling(width, heads), Pooling(width, heads)
        self.policy_head = mlp([width, width, proto_dim], nn.ReLU, nn.Tanh, output_gain=0.01)   # z = tanh(.), Eq. 5
        self.value_head = mlp([width, width, 1], nn.ReLU, output_gain=1.0)
        self.log_std = nn.Parameter(torch.full((proto_dim,), float(log_std_init)))

    def encode(self, master_obs):
        """The trunk: (..., n * 10) -> tokens after self-attention (B, 1 + n, W), the empty one
        first, and which of them are padding (B, 1 + n)."""
        n = master_obs.shape[-1] // N_TOKEN_FEATURES
        tokens = self.obs_norm(master_obs).reshape(-1, n, N_TOKEN_FEATURES)              # (B, n, 10)
        present = tokens[..., PRESENT] > 0.5                                          # (B, n)
        x = torch.where(present[..., None], tokens[..., :PRESENT], 0.0)               # padding reads zeros
        h = torch.cat([self.empty.expand(len(x), -1, -1), self.embed(x)], 1)          # (B, 1 + n, W)
        absent = torch.cat([torch.zeros_like(present[:, :1]), ~present], 1)           # (B, 1 + n)
        attended, _ = self.attention(h, h, h, key_padding_mask=absent, need_weights=False)
        return self.norm(h + attended), absent

    def forward(self, master_obs):
        """Deterministic proto-plan, tanh-bounded (Eq. 5). (B, n * 10) -> (B, d), or (d,)."""
        z = self.policy_head(self.policy_pool(*self.encode(master_obs)))
        return z.reshape(*master_obs.shape[:-1], -1)

    def distribution(self, master_obs):
        """Diagonal Gaussian N(tanh mean, exp(log_std)^2) over z, as maps.Master's."""
        mean = self(master_obs)
        return Normal(mean, self.log_std.exp().expand_as(mean))

    def value(self, master_obs):
        """V_M(s^M). (B, n * 10) -> (B,), or ()."""
        return self.value_head(self.value_pool(*self.encode(master_obs))).reshape(master_obs.shape[:-1])


if __name__ == "__main__":
    for name, net in [("SetMaster", SetMaster()), ("maps.Master", Master())]:
        print(f"{name}: {sum(p.numel() for p in net.parameters()):,} parameters\n{net}\n")
