"""Tests for research/analyses.py: the machinery of the paper's analyses (§5.2), not the paper's numbers.

PCA on a matrix whose variances are known, the linear probe on separable and on random labels,
the danger label of §5.2.2 on a scripted near miss, the z and labels collected per decision, and
one small end-to-end run of the report on smoke-trained runs.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import env as E
import train
from maps import Master, Worker
from research import analyses as A
from scenarios import Scenario, V

REPO = Path(__file__).resolve().parent.parent


def test_pca_explained_variance_of_a_known_matrix():
    """Four points: (+-3, 0) and (0, +-1). The axes are the principal directions; the variances
    are 18/4 and 2/4, so PC1 explains 0.9 and PC2 0.1, and the projection on PC1 is +-3, 0, 0."""
    x = np.array([[3.0, 0.0], [-3.0, 0.0], [0.0, 1.0], [0.0, -1.0]]) + 7.0   # any offset
    projection, ratio = A.pca(x)
    assert ratio == pytest.approx([0.9, 0.1])
    assert np.abs(projection[:, 0]) == pytest.approx([3, 3, 0, 0])
    assert np.abs(projection[:, 1]) == pytest.approx([0, 0, 1, 1])


def test_pca_of_a_constant_proto_plan_has_no_variance_to_explain():
    """The paper's configuration saturates z at a constant (README): PCA then says nothing."""
    _, ratio = A.pca(np.ones((10, 4)))
    assert np.isnan(ratio).all()


@pytest.mark.slow
def test_linear_probe_separates_linearly_separable_labels_and_is_at_chance_on_random_ones():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 4))
    train_rows = np.arange(400) < 280
    separable = A.linear_probe(x, x[:, 2] > 0.5, train_rows)
    assert separable["balanced_accuracy"] > 0.95 and separable["accuracy"] > separable["majority"]
    random = A.linear_probe(x, rng.random(400) < 0.3, train_rows)
    assert 0.35 < random["balanced_accuracy"] < 0.65


def near_miss_env():
    """S-straight at the entry accelerating, N-straight 18 m back decelerating: they pass each
    other in their lanes, 2 m either side of the axis, so their centres come 4 m apart (< 5 m:
    dangerous by §5.2.2's definition) and nothing collides."""
    env = E.IntersectionEnv([Scenario("near-miss", (V("S", 0, "straight", True), V("N", 18, "straight", True)))], 2)
    env.reset(seed=0)
    return env


def test_opposing_vehicles_passing_in_their_lanes_come_4_m_apart_without_a_collision():
    env, distances, done, info = near_miss_env(), [], False, None
    while not done:
        distances.append(env.min_distance())
        _, _, terminated, truncated, info = env.step([E.ACCELERATE, E.DECELERATE])
        done = terminated or truncated
    assert min(distances) == pytest.approx(4.0, abs=0.05)
    assert not info["collision"]          # (N, slowing to a stop, never crosses: a time-out)
    assert distances[0] == pytest.approx(np.hypot(4.0, 22 + 18))   # (2, 11) and (-2, -29)


def test_min_distance_is_infinite_with_one_vehicle_on_the_road():
    env = E.IntersectionEnv([Scenario("alone", (V("S", 0, "straight", True),))], 1)
    env.reset(seed=0)
    assert env.min_distance() == float("inf")


def test_proto_plans_are_the_masters_mean_at_each_decision_with_its_danger_label_and_episode():
    torch.manual_seed(0)
    master, worker = Master(proto_dim=4), Worker(proto_dim=4)
    env = near_miss_env()
    z, danger, episode = A.collect_proto_plans(env, master, worker, episodes=2, seed=0)
    steps_per_episode = len(z) // 2
    assert episode.tolist() == [0] * steps_per_episode + [1] * steps_per_episode   # the same scenario twice
    assert z.shape == (len(z), 4) and np.abs(z).max() <= 1
    env.reset(seed=0)                           # replay the first episode: z and labels per state
    obs, expected_z, expected_danger = env._observe(), [], []
    from evaluate import maps_policy
    policy = maps_policy(master, worker)
    with torch.no_grad():
        for _ in range(steps_per_episode):
            expected_z.append(master(torch.as_tensor(obs["master"])).numpy())
            expected_danger.append(env.min_distance() < 5)
            obs, *_ = env.step(policy(obs, env))
    assert np.allclose(z[:steps_per_episode], expected_z)
    assert danger[:steps_per_episode].tolist() == expected_danger


@pytest.mark.slow
def test_report_end_to_end_on_smoke_runs(tmp_path, capsys):
    """research.analyses --no-train over smoke-trained "recipe" and "paper" runs: the report and the
    figures are written where --results says, and each condition's numbers are there."""
    for variant in ("recipe", "paper"):
        train.train(train.Config(**train.PRESETS["smoke"], out=str(tmp_path / "runs" / f"{variant}-seed42")))
    results = tmp_path / "results"
    assert A.main(["--no-train", "--only", "master", "pca", "dynamics", "--seeds", "42", "--episodes", "10",
                   "--jobs", "1", "--root", str(tmp_path / "runs"), "--results", str(results)]) == 0
    report = (results / "analyses.md").read_text()
    for text in ("z trained", "z random", "z zero", "PC1 explained variance", "Training dynamics"):
        assert text in report
    for name in ("master", "pca", "dynamics"):
        assert (results / "figures" / f"analysis_{name}.png").stat().st_size > 10_000
    data = json.loads((results / "analyses.json").read_text())
    assert set(data["master"]["recipe"][0]) == {"trained", "random", "zero"}
    assert set(data["made_by"]) == {"commit", "uncommitted_py", "command", "machine", "date"}   # provenance()


@pytest.mark.slow
def test_missing_runs_with_no_train_is_one_error_line(tmp_path):
    """`python -m research.analyses --no-train` with no finished runs, from a shell (where a traceback
    would really show): the whole of stderr is one `error:` line naming the missing variants,
    exit status 2, nothing on stdout and no report written."""
    proc = subprocess.run([sys.executable, "-m", "research.analyses", "--no-train", "--only", "dim", "--root", str(tmp_path),
                           "--results", str(tmp_path / "results")], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and proc.stdout == "", proc.stderr
    assert proc.stderr == (f"error: no finished runs of d2, d4, d8, d16 under {tmp_path} "
                           "(run without --no-train)\n")
    assert not (tmp_path / "results").exists()
