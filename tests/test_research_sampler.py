"""Tests for research/sampler.py: prioritized configuration sampling (research/train.py
--prioritized-scenarios; lever c of docs/levers.md)."""

import numpy as np
import pytest

from research.sampler import PrioritizedSampler


def sampler_with_history():
    """Three configurations: 0 failed its 5 episodes (1-5), 1 and 2 succeeded in theirs (6-10, 11-15)."""
    sampler = PrioritizedSampler(3)
    for episode in range(1, 16):
        sampler.record((episode - 1) // 5, success=episode > 5, episode=episode)
    return sampler


@pytest.mark.slow
def test_prioritized_sampler_draws_a_failing_configuration_more_often_than_succeeding_ones():
    """PLR's mix by hand, for episode 16: scores (1, 0, 0) -> ranks (1, 2.5, 2.5) (the tie shares
    its mean rank) -> h = (1, 0.4, 0.4), P_S = (5/9, 2/9, 2/9); staleness 16 - (5, 10, 15) =
    (11, 6, 1), P_C = (11, 6, 1) / 18; P = 0.9 P_S + 0.1 P_C = (0.5611, 0.2333, 0.2056). 3,000
    draws: the failing configuration about 56% of them."""
    sampler = sampler_with_history()
    np.testing.assert_allclose(sampler.probabilities(16), [0.5 + 11 / 180, 0.2 + 6 / 180, 0.2 + 1 / 180])
    rng = np.random.default_rng(0)
    counts = np.bincount([sampler.draw(rng, 16) for _ in range(3000)], minlength=3)
    assert counts[0] > 1.5 * max(counts[1], counts[2]) and abs(counts[0] / 3000 - 0.561) < 0.03


def test_prioritized_sampler_tries_unplayed_configurations_first_and_only_record_changes_it():
    """A configuration with no episode scores as a failure: with nothing played the draw is
    uniform, and once two of three failed and one succeeded, the unplayed one ties with the
    failures. Drawing changes nothing (the same rng state draws the same); the state round-trips."""
    sampler = PrioritizedSampler(4)
    np.testing.assert_allclose(sampler.probabilities(1), [0.25] * 4)
    for index, success in [(0, False), (1, False), (2, True)]:
        sampler.record(index, success, index + 1)
    p = sampler.probabilities(4)
    assert p[3] > p[2] and p[0] > p[2] and p[1] > p[2]
    draws = [sampler.draw(np.random.default_rng(7), 4) for _ in range(2)]
    assert draws[0] == draws[1] and np.array_equal(sampler.probabilities(4), p)
    copy = PrioritizedSampler(4)
    copy.load_state_dict(sampler.state_dict())
    np.testing.assert_array_equal(copy.probabilities(4), p)


def test_prioritized_sampler_scores_the_last_window_of_episodes_only():
    """Failure rate over the last PLR_WINDOW = 5 episodes: 5 failures then 5 successes score 0,
    like a configuration that always succeeded (the staleness term apart)."""
    sampler = PrioritizedSampler(2)
    for episode in range(1, 11):
        sampler.record(0, success=episode > 5, episode=episode)
        sampler.record(1, success=True, episode=episode)
    np.testing.assert_allclose(sampler.probabilities(11), [0.5, 0.5])
