"""Tests for research/capacity.py: the margin planner's labels, the views the models read and the
models themselves (the capacity check of docs/ceiling.md)."""
import numpy as np
import torch

import env as E
import scenarios as S
import vector_env as V
from research import capacity as C


def test_the_labels_are_the_teachers_and_the_paper_view_is_the_plain_observation():
    """label() drives with the margin planner and keeps every learner's state with its route; view()
    without the route gives back exactly what the paper's observation (Eqs. 2-4) holds."""
    scenarios = S.configurations()[:4]
    data, success = C.label(scenarios)
    assert success == 1.0                      # the margin planner solves the 72
    assert data["master"].shape[1:] == (E.N_ROUTE_FEATURES * E.N_MAX,) and data["kinematics"].shape[1:] == (7,)
    assert set(np.unique(data["label"])) <= {E.DECELERATE, E.ACCELERATE}
    m_obs, own, labels = C.view(data, route=False)
    venv = V.VectorIntersectionEnv(scenarios, 3, 4, autoreset_mode=V.AutoresetMode.DISABLED)
    obs, _ = venv.reset(options={"scenarios": scenarios})
    assert torch.equal(m_obs[0], torch.as_tensor(obs["master"][0]))        # the first label: episode 0's start
    assert torch.equal(own[0], torch.as_tensor(obs["workers"][0, 0]))
    assert m_obs.shape[1] == E.N_KINEMATICS * E.N_MAX and len(labels) == len(data["label"])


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
