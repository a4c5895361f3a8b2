"""pytest configuration: the repo root is importable (pytest puts this file's folder on sys.path),
and torch uses one thread, as the scripts do (tiny MLPs are fastest and steadiest that way).

The `recount` fixture recounts the §4.4 metrics of an evaluation from the env's step rewards
(Eq. 7) alone, so tests can check evaluate.evaluate's bookkeeping against an independent count.
`assert_same` compares checkpoints piece by piece (the determinism and resume tests).
"""
import signal

import numpy as np
import pytest
import torch

import env as E

torch.set_num_threads(1)


def recount_episodes(env, policy, episodes, seed):
    """Play `episodes` episodes as evaluate.evaluate does (reset(seed) once, then one stream of
    draws) and count the §4.4 metrics from the Worker rewards of every step, not from the env's
    info: a learner crossed on the step it got +R_success (its travel time is that step's number),
    crashed on a -R_collision; an episode is a success when every learner crossed, a time-out when
    it was truncated, else (terminated with someone left on the road) a collision. Every step
    checks that the policy sees one row of kinematics per learner.

    (A crash between two background vehicles on the very step the last learner crosses would be
    counted a success here and a collision by the env; the configurations have no such case.)
    Returns a dict shaped like evaluate.evaluate's."""
    k = env.n_learners
    rewards, travel, successes, collisions, timeouts = [], [], 0, 0, 0
    for n in range(episodes):
        obs, _ = env.reset(seed=seed if n == 0 else None)
        total, crossed_at, crashed, step = 0.0, {}, False, 0
        terminated = truncated = False
        while not (terminated or truncated):
            assert obs["workers"].shape == (k, 4)
            obs, reward, terminated, truncated, _ = env.step(policy(obs, env))
            step += 1
            for i, r in enumerate(reward["workers"]):
                if r == E.R_SUCCESS:
                    crossed_at[i] = step
                elif r == -E.R_COLLISION:
                    crashed = True
            total += reward["workers"].sum()
        success = len(crossed_at) == k and not crashed
        successes += success
        timeouts += bool(truncated)
        collisions += bool(terminated) and not success
        rewards.append(float(total))
        travel.extend(crossed_at[i] for i in sorted(crossed_at))
    return {"episodes": episodes, "learners": k, "success_rate": successes / episodes,
            "collision_rate": 1 - successes / episodes, "collisions": collisions, "timeouts": timeouts,
            "mean_reward": float(np.mean(rewards)), "episode_rewards": rewards,
            "avg_travel_time": float(np.mean(travel)) if travel else float("nan")}


@pytest.fixture
def recount():
    """recount(env, policy, episodes, seed) -> the §4.4 metrics recounted from Eq. 7's rewards."""
    return recount_episodes


def assert_same(a, b, where="checkpoint"):
    """Recursive equality of checkpoint pieces: tensors bit for bit, dicts key by key."""
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for n, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{n}]")
    else:
        assert a == b or (a != a and b != b), where        # NaN == NaN (a travel time with no arrival)


def like_a_terminal():
    """preexec_fn of a command a test interrupts with Ctrl-C: SIGINT's default action, as a
    terminal's foreground command has it. A shell starts background jobs (`pytest &`) with SIGINT
    ignored, and an ignored SIGINT stays ignored across exec, so the test would not test Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
