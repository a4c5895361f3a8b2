"""VN-MADDPG: MADDPG with variable noise and importance-sampled replay (Zhang et al. 2024,
Electronics 13(16):3180), the actor-critic baseline of MAPS §4.3 / Table 2, in plain PyTorch.

    python -m baselines.vn_maddpg --seed 42 --out runs/baselines/vn-maddpg-seed42
    python -m baselines.vn_maddpg --resume runs/baselines/vn-maddpg-seed42   # after Ctrl-C: the same numbers
    python -m baselines.vn_maddpg --help       # every Config field with its source

Parts, each from its original paper:
- decentralized actors mu(o_i) over each learner's own kinematics, one shared set of weights, and
  centralized critics Q_i(x, a_1..a_k), one per learner, trained on that learner's Eq. 7 reward
  (MADDPG, Lowe et al. 2017, Eqs. 5-6);
- discrete actions (decelerate / accelerate) through the straight-through Gumbel-softmax
  (Jang et al. 2017, §2-3): one-hot forward, the softmax's gradient backward, as MADDPG's code
  does for discrete action spaces;
- variable noise (Zhang et al.): Gaussian exploration noise on the actor's action vector whose
  scale decays every episode, so the learned policy takes over as training goes;
- importance sampling (Zhang et al.): proportional prioritized replay with importance weights
  (Schaul et al. 2016, §3.3-3.4), the priority of a transition being its critics' |TD error|.
Every choice the papers leave open is marked "ours" or names its source.
"""
import sys
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from tqdm import tqdm

import env as E
from baselines import common
from baselines.common import (RunFolder, greedy_policy, load_replay, make_env, play_episode, replay_state,
                              stops_cleanly)
from maps import mlp
from train import SEEDS, checkpoint_fits, load_checkpoint, option, seed_everything, validate

ALGO = "vn-maddpg"   # config.json's "algo"


@dataclass
class Config:
    # environment (MAPS §4.2-4.3)
    learners: int = option(3, "learning vehicles (MAPS §4.2.3: 3 of the 5)", f"[1, {E.N_MAX}]")
    episodes: int = option(900, "training episodes (MAPS §4.3: 900)", "[1, inf)")
    # networks (MADDPG: two hidden layers of 64)
    hidden: int = option(64, "width of the actor's and critics' two hidden layers (MADDPG)", "[1, inf)")
    # learning (MADDPG where Zhang et al. are silent)
    actor_lr: float = option(1e-3, "actor Adam step size (MADDPG: 1e-2 with 1 update per 100 steps; ours: 1 per step)",
                             "(0, 1]")
    critic_lr: float = option(1e-3, "critic Adam step size (as actor_lr)", "(0, 1]")
    gamma: float = option(0.95, "discount (MADDPG)", "[0, 1]")
    tau: float = option(0.01, "soft target update rate (MADDPG)", "(0, 1]")
    batch_size: int = option(256, "minibatch of transitions (MADDPG: 1024; ours, for a CPU)", "[1, inf)")
    buffer_size: int = option(100_000, "replay capacity in transitions (MADDPG: 1e6; every run fits)", "[1, inf)")
    learning_starts: int = option(256, "transitions stored before the first update (ours)", "[1, inf)")
    grad_norm_clip: float = option(0.5, "gradient clipping norm (MADDPG code)", "(0, inf)")
    logit_reg: float = option(1e-3, "weight of the actor's mean squared logits (MADDPG code)", "[0, inf)")
    gumbel_tau: float = option(1.0, "Gumbel-softmax temperature (MADDPG code)", "(0, inf)")
    reward_scale: float = option(0.01, "Eq. 7 reward multiplier for the critics, so Q is O(1) (ours)", "(0, inf)")
    # variable noise (Zhang et al.; schedule ours)
    noise_start: float = option(0.5, "initial std of the Gaussian noise on the action vector (ours)", "[0, inf)")
    noise_decay: float = option(0.995, "noise std multiplier per episode (ours)", "(0, 1]")
    noise_min: float = option(0.05, "floor of the noise std (ours)", "[0, inf)")
    # prioritized replay (Schaul et al. 2016, proportional)
    per_alpha: float = option(0.6, "priority exponent alpha (Schaul et al.)", "[0, inf)")
    per_beta_start: float = option(0.4, "importance-weight exponent beta at the start, annealed to 1 (Schaul et al.)",
                                   "[0, 1]")
    per_eps: float = option(1e-6, "added to |TD error| so no priority is 0 (Schaul et al.)", "(0, inf)")
    # I/O
    seed: int = option(42, "random seed (MAPS App. A)", SEEDS)
    out: str = option("", "run folder (default runs/baselines/vn-maddpg-seed<SEED>)")
    force: bool = option(False, "overwrite --out if it already holds a run (its summary.json goes first)")
    checkpoint_every: int = option(100, "episodes between checkpoints (ours)", "[1, inf)")
    progress: bool = option(True, "show a tqdm progress bar")

    def __post_init__(self):
        validate(self, [(self.buffer_size >= self.batch_size, "--buffer-size must be >= --batch-size")])
        self.out = self.out or f"runs/baselines/vn-maddpg-seed{self.seed}"


# --- Gumbel-softmax -----------------------------------------------------------------------------------
def gumbel_softmax(logits, tau=1.0):
    """Straight-through Gumbel-softmax (Jang et al. 2017, §2-3): a one-hot sample of
    softmax(logits) forward, the gradient of softmax((logits + g) / tau) backward, g ~ Gumbel(0, 1)."""
    u = torch.rand_like(logits).clamp(1e-10, 1 - 1e-10)
    soft = F.softmax((logits - torch.log(-torch.log(u))) / tau, dim=-1)
    hard = F.one_hot(soft.argmax(-1), logits.shape[-1]).to(soft.dtype)
    return hard - soft.detach() + soft


# --- prioritized replay ----------------------------------------------------------------------------------
class PrioritizedReplay:
    """Proportional prioritized replay (Schaul et al. 2016, §3.3-3.4).

    P(j) = p_j^alpha / sum_i p_i^alpha, p_j = |delta_j| + eps; a new transition gets the largest
    priority so far. Importance weights w_j = (N P(j))^-beta / max_i w_i, the max over the whole
    buffer (that of the smallest priority). Sampling is with replacement, by numpy `rng`."""

    def __init__(self, capacity, shapes, alpha, eps):
        self.data = {k: np.zeros((capacity, *shape), dtype) for k, (shape, dtype) in shapes.items()}
        self.priorities = np.zeros(capacity)
        self.capacity, self.alpha, self.eps = capacity, alpha, eps
        self.size = self.next = 0

    def __len__(self):
        return self.size

    def add(self, transition):
        for k, v in transition.items():
            self.data[k][self.next] = v
        self.priorities[self.next] = self.priorities[:self.size].max() if self.size else 1.0
        self.next, self.size = (self.next + 1) % self.capacity, min(self.size + 1, self.capacity)

    def probabilities(self):
        p = self.priorities[:self.size] ** self.alpha
        return p / p.sum()

    def sample(self, batch, beta, rng):
        """(indices, {key: tensor}, importance weights (batch,) tensor)."""
        P = self.probabilities()
        idx = rng.choice(self.size, size=batch, p=P)
        weights = (self.size * P[idx]) ** -beta / (self.size * P.min()) ** -beta
        return idx, {k: torch.as_tensor(v[idx]) for k, v in self.data.items()}, torch.as_tensor(weights, dtype=torch.float32)

    def update_priorities(self, idx, td_errors):
        self.priorities[idx] = np.abs(td_errors) + self.eps

    def state_dict(self):
        return replay_state({**self.data, "priorities": self.priorities}, self.size, next=self.next)

    def load_state_dict(self, state):
        counters = load_replay({**self.data, "priorities": self.priorities}, state)
        self.size, self.next = counters["size"], counters["next"]


# --- the learner -------------------------------------------------------------------------------------------
def actor_network(hidden):
    """mu(o_i): own kinematics [x, y, vx, vy] -> logits of (decelerate, accelerate); shared by all
    learners (ours: MADDPG gives each agent its own; sharing lets it drive 5 in the zero-shot test)."""
    return mlp([4, hidden, hidden, 2], nn.ReLU)


class VNMADDPG:
    """The shared actor, one centralized critic per learner, their targets and optimizers."""

    def __init__(self, cfg):
        self.cfg, k = cfg, cfg.learners
        critic_in = 4 * E.N_MAX + k * 4 + k * 2      # x = (s^M, o_1..o_k) and (a_1..a_k) one-hot
        self.actor, self.target_actor = actor_network(cfg.hidden), actor_network(cfg.hidden)
        make_critics = lambda: nn.ModuleList(mlp([critic_in, cfg.hidden, cfg.hidden, 1], nn.ReLU) for _ in range(k))
        self.critics, self.target_critics = make_critics(), make_critics()
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critics.load_state_dict(self.critics.state_dict())
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=cfg.critic_lr)
        self.updates = 0

    @staticmethod
    def critic_input(state, obs, actions):
        """[x, a] = [s^M, o_1..o_k, a_1..a_k]: state (B, S), obs (B, k, 4), actions (B, k, 2) one-hot."""
        return torch.cat([state, obs.flatten(1), actions.flatten(1)], -1)

    def q_values(self, critics, state, obs, actions):
        """Q_i(x, a) for every learner i -> (B, k)."""
        x = self.critic_input(state, obs, actions)
        return torch.cat([critic(x) for critic in critics], -1)

    def act(self, obs, noise_std, rng):
        """Behaviour action: argmax of softmax(mu(o_i)) plus N(0, noise_std^2) noise (variable noise)."""
        with torch.no_grad():
            probs = F.softmax(self.actor(torch.as_tensor(obs["workers"])), -1).numpy()
        return (probs + noise_std * rng.standard_normal(probs.shape)).argmax(-1)

    def update(self, replay, beta, rng):
        cfg = self.cfg
        idx, b, w = replay.sample(cfg.batch_size, beta, rng)
        alive, next_alive = b["alive"], b["next_alive"]                           # (B, k)
        actions = F.one_hot(b["actions"], 2).float() * alive.unsqueeze(-1)        # finished learners: zeros
        # critics: y_i = r_i + gamma (1 - done_i) Q'_i(x', a'_1..a'_k), a'_j = mu'(o'_j) (MADDPG Eq. 6)
        with torch.no_grad():
            next_actions = gumbel_softmax(self.target_actor(b["next_obs"]), cfg.gumbel_tau) * next_alive.unsqueeze(-1)
            next_q = self.q_values(self.target_critics, b["next_state"], b["next_obs"], next_actions)
            y = b["rewards"] * cfg.reward_scale + cfg.gamma * (1 - b["done"]) * next_q
        q = self.q_values(self.critics, b["state"], b["obs"], actions)
        td = (y - q) * alive                                                     # (B, k)
        critic_loss = (w.unsqueeze(-1) * td ** 2).sum() / alive.sum()             # importance-weighted
        if not torch.isfinite(critic_loss):    # stop before a NaN reaches the weights
            raise FloatingPointError(f"the VN-MADDPG critic loss is {critic_loss.item()} (update {self.updates + 1})")
        self.critic_opt.zero_grad()
        critic_loss.backward()
        nn.utils.clip_grad_norm_(self.critics.parameters(), cfg.grad_norm_clip)
        self.critic_opt.step()
        replay.update_priorities(idx, (td.abs().sum(-1) / alive.sum(-1)).detach().numpy())
        # actor: ascend Q_i with learner i's action from mu(o_i), the others' from the replay (MADDPG Eq. 5)
        logits = self.actor(b["obs"])                                             # (B, k, 2)
        policy_actions = gumbel_softmax(logits, cfg.gumbel_tau)
        q_pi = []
        for i in range(cfg.learners):
            joint = actions.clone()
            joint[:, i] = policy_actions[:, i]
            q_pi.append(self.critics[i](self.critic_input(b["state"], b["obs"], joint)))
        q_pi = torch.cat(q_pi, -1)
        actor_loss = -(q_pi * alive).sum() / alive.sum() + cfg.logit_reg * (logits ** 2).mean()
        if not torch.isfinite(actor_loss):
            raise FloatingPointError(f"the VN-MADDPG actor loss is {actor_loss.item()} (update {self.updates + 1})")
        self.actor_opt.zero_grad()
        actor_loss.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_norm_clip)
        self.actor_opt.step()
        with torch.no_grad():   # soft target updates (MADDPG, tau)
            for net, target in ((self.actor, self.target_actor), (self.critics, self.target_critics)):
                for p, tp in zip(net.parameters(), target.parameters()):
                    tp.mul_(1 - cfg.tau).add_(cfg.tau * p)
        self.updates += 1
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(), "q": q.mean().item()}

    def state_dict(self):
        return {"actor": self.actor.state_dict(), "critics": self.critics.state_dict(),
                "target_actor": self.target_actor.state_dict(), "target_critics": self.target_critics.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "updates": self.updates}

    def load_state_dict(self, state):
        for key in ("actor", "critics", "target_actor", "target_critics", "actor_opt", "critic_opt"):
            getattr(self, key).load_state_dict(state[key])
        self.updates = state["updates"]


def transitions(ep):
    """The joint transitions (s, o, a, r, s', o') of one play_episode result, with each learner's
    masks: alive (it acted), done (its path ended: no bootstrap), next_alive (it acts at t + 1)."""
    for t in range(len(ep["actions"])):
        yield {"state": ep["state"][t], "obs": ep["obs"][t], "actions": ep["actions"][t], "rewards": ep["rewards"][t],
               "alive": ep["alive"][t], "done": ep["done"][t], "next_state": ep["state"][t + 1],
               "next_obs": ep["obs"][t + 1], "next_alive": ep["alive"][t + 1]}


def replay_shapes(k):
    f, S_dim = np.float32, 4 * E.N_MAX
    return {"state": ((S_dim,), f), "obs": ((k, 4), f), "actions": ((k,), np.int64), "rewards": ((k,), f),
            "alive": ((k,), f), "done": ((k,), f), "next_state": ((S_dim,), f), "next_obs": ((k, 4), f),
            "next_alive": ((k,), f)}


# --- training ----------------------------------------------------------------------------------------------
def noise_at(cfg, episode):
    """Variable noise: noise_start * noise_decay^episode, floored at noise_min (schedule ours)."""
    return max(cfg.noise_min, cfg.noise_start * cfg.noise_decay ** episode)


def train(cfg, resume=False):
    """cfg.episodes of MADDPG, one gradient step per environment step; returns summary.json's
    content. resume=True continues cfg.out's checkpoint (common.RunFolder)."""
    torch.set_num_threads(1)
    seed_everything(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    env = make_env(cfg)
    learner = VNMADDPG(cfg)
    replay = PrioritizedReplay(cfg.buffer_size, replay_shapes(cfg.learners), cfg.per_alpha, cfg.per_eps)
    run = RunFolder(cfg, ALGO, learner, replay, rng, env, resume)
    bar = tqdm(total=cfg.episodes, initial=run.episodes, disable=not cfg.progress, dynamic_ncols=True)
    with stops_cleanly(cfg.out, run.log):
        for n in range(run.episodes, cfg.episodes):
            noise = noise_at(cfg, n)
            beta = cfg.per_beta_start + (1.0 - cfg.per_beta_start) * n / max(cfg.episodes - 1, 1)   # annealed to 1
            ep = play_episode(env, lambda obs: learner.act(obs, noise, rng))
            infos = []
            for transition in transitions(ep):
                replay.add(transition)
                if len(replay) >= cfg.learning_starts:
                    infos.append(learner.update(replay, beta, rng))
            if infos and (n + 1) % 10 == 0:
                run.log.update({"update": learner.updates, "episode": n + 1, "phase": "phase2", "noise_std": noise,
                                "per_beta": beta, **{f"maddpg/{k}": float(np.mean([i[k] for i in infos])) for k in infos[0]}})
            run.episode(ep["stats"])
            bar.update()
            bar.set_postfix_str(f"noise {noise:.2f} SR20 {np.mean([s['success'] for s in run.train[-20:]]):.2f}")
    bar.close()
    return run.finish()


def load_policy(run_dir):
    """(config dict, policy): the deterministic decentralized policy, argmax of mu(o_i) per learner,
    for any number of learners (shared weights)."""
    state = load_checkpoint(run_dir, ALGO, needs=("learners", "hidden"), config=Config)
    with checkpoint_fits(run_dir, f"is not a usable {ALGO} checkpoint"):
        actor = actor_network(state["config"]["hidden"])
        actor.load_state_dict(state["actor"])
    return state["config"], greedy_policy(actor)


def main(argv=None):
    return common.main(Config, ALGO, train, "Train VN-MADDPG (variable-noise MADDPG), a MAPS Table 2 baseline.", argv)


if __name__ == "__main__":
    sys.exit(main())
