"""Tests for research/capacity.py: the margin planner's labels, the views the models read and the
models themselves (the capacity check of docs/ceiling.md)."""
import numpy as np
import pytest
import torch

import env as E
import scenarios as S
import vector_env as V
from research import capacity as C
from research.routes import N_ROUTE_FEATURES


def test_the_labels_are_the_teachers_and_the_paper_view_is_the_plain_observation():
    """label() drives with the margin planner and keeps every learner's state with its route; view()
    without the route gives back exactly what the paper's observation (Eqs. 2-4) holds."""
    scenarios = S.configurations()[:4]
    data, success = C.label(scenarios)
    assert success == 1.0                      # the margin planner solves the 72
    assert data["master"].shape[1:] == (N_ROUTE_FEATURES * E.N_MAX,) and data["kinematics"].shape[1:] == (7,)
    assert set(np.unique(data["label"])) <= {E.DECELERATE, E.ACCELERATE}
    m_obs, own, labels = C.view(data, route=False)
    venv = V.VectorIntersectionEnv(scenarios, 3, 4, autoreset_mode=V.AutoresetMode.DISABLED)
    obs, _ = venv.reset(options={"scenarios": scenarios})
    assert torch.equal(m_obs[0], torch.as_tensor(obs["master"][0]))        # the first label: episode 0's start
    assert torch.equal(own[0], torch.as_tensor(obs["workers"][0, 0]))
    assert m_obs.shape[1] == E.N_KINEMATICS * E.N_MAX and len(labels) == len(data["label"])


@pytest.mark.slow
def test_the_models_have_the_named_widths_and_a_fit_learns_its_labels():
    """The paper's model is maps.py's networks (Master 20-128-256-128-4, Worker 8-64-32-16-8-2); the
    wide full view reads s^M beside its own state and z; fitting separable labels reaches them."""
    master, worker = C.make_model(C.MODELS["paper"][1], 0)
    assert [m.out_features for m in master.policy_net if isinstance(m, torch.nn.Linear)] == [128, 256, 128, 4]
    assert [m.in_features for m in worker.policy_net if isinstance(m, torch.nn.Linear)][0] == 8
    master, worker = C.make_model(C.MODELS["sees-all-route-wide"][1], 0)
    assert worker.policy_net[0].in_features == 7 + 16 + 7 * E.N_MAX and master.policy_net[0].in_features == 35
    rng = np.random.default_rng(0)
    m_obs = torch.as_tensor(rng.normal(size=(512, 35)), dtype=torch.float32)
    own = torch.as_tensor(rng.normal(size=(512, 7)), dtype=torch.float32)
    labels = (own[:, 0] > 0).long()            # accelerate when x > 0
    curve = C.fit_model(master, worker, (m_obs, own, labels), 300, 0, True)
    assert curve[-1][1] > 0.95 and curve[-1][0] == 300


def test_the_labels_are_cached_by_their_configurations(tmp_path, monkeypatch):
    """cached_label labels once and keeps the arrays, the teacher's SR and the CPU it took; the
    same configurations then come back from the cache without driving, other ones are labelled
    under another name, and no cache labels every time and writes nothing."""
    scenarios = S.configurations()[:2]
    data, success, cpu, cached = C.cached_label(scenarios, tmp_path)
    assert not cached and success == 1.0 and cpu > 0 and len(list(tmp_path.iterdir())) == 1
    monkeypatch.setattr(C, "label", lambda _: (_ for _ in ()).throw(AssertionError("labelled again")))
    again, success_again, cpu_again, cached = C.cached_label(scenarios, tmp_path)
    assert cached and (success_again, cpu_again) == (success, cpu)
    assert all(np.array_equal(again[k], data[k]) and again[k].dtype == data[k].dtype for k in data)
    monkeypatch.setattr(C, "label", lambda s: ({"master": np.zeros((0, 35)), "kinematics": np.zeros((0, 7)),
                                                "label": np.zeros(0, int)}, 0.5))
    assert C.cached_label(S.configurations()[2:3], tmp_path)[3] is False and len(list(tmp_path.iterdir())) == 2
    assert C.cached_label(scenarios, None)[1] == 0.5 and len(list(tmp_path.iterdir())) == 2
