"""Tests for playing ahead (train.PlayAhead, --play-ahead, --cores): the next batch plays before the
current batch's PPO update, with the parameters from before it, here or on a second core, with the
same numbers either way; and a run interrupted with a batch played ahead resumes to the same run.

Each run is tiny: no Phase 1, 2 cycles of 5 episodes in batches of 2 (a cycle's last batch is 1).
"""
import pytest
import torch

import train
from test_train import assert_same_run, load, rows, smoke, train_interrupted, updates

TINY = dict(phase1=False, cycles=2, episodes_per_cycle=5, episodes_per_update=2, lockstep=2, obs_norm=True,
            reward_norm=True, play_ahead=True)


def weights(trainer):
    """The Workers' and the Master's parameters as they are now (copies)."""
    return [p.detach().clone() for net in (trainer.master, trainer.worker) for p in net.parameters()]


def same(a, b):
    return all(torch.equal(x, y) for x, y in zip(a, b))


def test_each_batch_plays_with_the_parameters_from_before_the_previous_batchs_update(tmp_path, monkeypatch):
    """Per cycle, the first batch plays with the parameters as they are (nothing is ahead of it); every
    later batch of the cycle plays before the previous batch's update, so with the parameters from
    before that update: one update behind. A cycle's last batch starts nothing ahead."""
    events, play, update = [], train.Trainer.play, train.Trainer.update

    def spy_play(self, phase, episodes, *args, **kwargs):
        events.append(("play", list(episodes), weights(self)))
        return play(self, phase, episodes, *args, **kwargs)

    def spy_update(self, episodes, phase, cycle):
        events.append(("update", None, weights(self)))
        update(self, episodes, phase, cycle)
    monkeypatch.setattr(train.Trainer, "play", spy_play)
    monkeypatch.setattr(train.Trainer, "update", spy_update)
    train.train(smoke(tmp_path, **TINY))
    assert [(kind, episodes) for kind, episodes, _ in events] == [
        ("play", [1, 2]), ("play", [3, 4]), ("update", None), ("play", [5]), ("update", None), ("update", None),
        ("play", [6, 7]), ("play", [8, 9]), ("update", None), ("play", [10]), ("update", None), ("update", None)]
    for n in (1, 3, 7, 9):            # each batch played ahead sees what the next update starts from
        assert same(events[n][2], events[n + 1][2])
    assert not same(events[3][2], events[5][2])      # batch [5] played before the second update: behind it


def test_two_cores_give_the_numbers_of_one(tmp_path):
    """--cores 2 plays the batch ahead in a forked process from the state it is sent: the same
    episodes.csv, updates.jsonl and checkpoint as playing it here, and the numbers differ from a run
    that does not play ahead (its batches play with the parameters after each update)."""
    one, two = smoke(tmp_path / "one", **TINY), smoke(tmp_path / "two", **TINY, cores=2)
    train.train(one)
    train.train(two)
    assert_same_run(one.out, two.out)
    on_policy = smoke(tmp_path / "on-policy", **{**TINY, "play_ahead": False})
    train.train(on_policy)
    assert rows(on_policy.out)[:2] == rows(one.out)[:2]         # the first batch: the same parameters
    assert updates(on_policy.out) != updates(one.out)


@pytest.mark.parametrize("cores", [pytest.param(1, marks=pytest.mark.slow), 2])
def test_ctrl_c_with_a_batch_played_ahead_resumes_to_the_uninterrupted_run(cores, tmp_path, monkeypatch):
    """Ctrl-C during the fifth update (of batch [8, 9], with [10] played ahead): the checkpoint
    written before [8, 9] was taken holds 7 episodes and the state [8, 9] was played ahead from, and
    --resume plays [8, 9] again from it: the run that was never interrupted, byte for byte."""
    reference = smoke(tmp_path / "a", **TINY, cores=cores)
    cfg = smoke(tmp_path / "b", **TINY, cores=cores, checkpoint_seconds=0.0)
    train.train(reference)
    assert train_interrupted(monkeypatch, cfg, 5).code == 130
    state = load(cfg.out)
    assert state["progress"]["episode"] == 7 and state["ahead"] is not None
    train.train(train.parse_args(["--resume", cfg.out])[0], resume=True)
    assert_same_run(reference.out, cfg.out)
    assert load(cfg.out)["ahead"] is None                        # a finished run has nothing ahead


def test_two_cores_without_playing_ahead_is_a_config_error():
    with pytest.raises(train.ConfigError, match="--cores 2 plays a batch ahead: add --play-ahead"):
        train.Config(cores=2)
