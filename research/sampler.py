"""Prioritized configuration sampling, `python -m research.train --prioritized-scenarios` (lever c
of docs/levers.md; ours, not the paper's method): PrioritizedSampler and its PLR_* settings.

    sampler = PrioritizedSampler(len(configurations))
    index = sampler.draw(rng, episode)              # which configuration episode `episode` plays
    sampler.record(index, success, episode)         # its outcome, once the episode is back
"""
import numpy as np

PLR_WINDOW = 5          # a configuration's score: its failure rate over its last 5 episodes (ours)
PLR_TEMPERATURE = 1.0   # beta: h(S_i)^(1/beta) = 1 / rank (ours; PLR's 0.1, tuned for continuous value-loss
                        # scores, puts nearly every draw on the top group of tied failure rates)
PLR_STALENESS = 0.1     # rho, the staleness share of the mix (PLR's value)


class PrioritizedSampler:
    """Prioritized level replay over a run's configurations (Jiang et al. 2021, "Prioritized Level
    Replay", §3), scored by failures instead of PLR's value losses: configurations where recent
    episodes failed are drawn more often.

    S_i, the score of configuration i, is its failure rate over its last PLR_WINDOW episodes (1
    while it has none, so each is tried early). The draw mixes rank prioritization and staleness:

        P(i) = (1 - rho) h_i^(1/beta) / sum_j h_j^(1/beta) + rho (c - C_i) / sum_j (c - C_j),

    h_i = 1 / rank(S_i) (rank 1: the highest score; tied scores share their mean rank, so the draw
    does not depend on the configurations' order), c the episode being drawn for, C_i the episode
    that last played i (0: none). `draw` changes nothing; `record` takes in an episode's outcome
    (train.py calls it in episode order, once a batch is back, for the episodes it keeps).
    """

    def __init__(self, n, window=PLR_WINDOW, temperature=PLR_TEMPERATURE, staleness=PLR_STALENESS):
        self.window, self.temperature, self.staleness = window, temperature, staleness
        self.failures = [[] for _ in range(n)]      # per configuration: 1 failed, 0 succeeded, last `window`
        self.last_played = [0] * n                  # C_i

    def probabilities(self, episode):
        """P(i) for a draw for episode number `episode` (> every C_i). -> (n,)"""
        scores = np.array([np.mean(f) if f else 1.0 for f in self.failures])
        ranks = np.empty(len(scores))
        ranks[np.argsort(-scores, kind="stable")] = np.arange(1, len(scores) + 1)
        for score in np.unique(scores):             # ties share their mean rank
            ranks[scores == score] = ranks[scores == score].mean()
        h = ranks ** (-1.0 / self.temperature)
        stale = episode - np.array(self.last_played, float)
        return (1 - self.staleness) * h / h.sum() + self.staleness * stale / stale.sum()

    def draw(self, rng, episode):
        """The index of the configuration episode `episode` plays, drawn with `rng` (np.random.Generator)."""
        p = self.probabilities(episode)
        return int(rng.choice(len(p), p=p))

    def record(self, index, success, episode):
        """Episode `episode` played configuration `index` and succeeded or not."""
        self.failures[index] = (self.failures[index] + [1 - int(success)])[-self.window:]
        self.last_played[index] = episode

    def state_dict(self):
        return {"failures": [list(f) for f in self.failures], "last_played": list(self.last_played)}

    def load_state_dict(self, state):
        self.failures = [list(f) for f in state["failures"]]
        self.last_played = list(state["last_played"])
