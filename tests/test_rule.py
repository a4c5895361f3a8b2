"""Tests for tools/rule.py: the rule-based reference policy (privileged, centralized; not MAPS)."""

import pytest

import env as E
import scenarios as S
from tools import coordination as C
from tools import rule as R


@pytest.mark.slow
def test_rule_policy_drives_every_rotation_of_a_base_scenario_the_same_way():
    """§4.2.1: a rotation changes only the approach directions, so the rule policy must give the
    same outcome and the same per-learner travel times at 0, 90, 180 and 270 degrees (6 of the
    18 bases; the generator checks every rotation of every base)."""
    env = E.IntersectionEnv(S.configurations(), 3)
    for base in S.BASE_SCENARIOS[::3]:
        runs = [C.run_episode(env, R.rule_policy, S.rotate(base, k)) for k in range(4)]
        for info in runs[1:]:
            assert info["success"] == runs[0]["success"], base.name
            assert info["travel_time"].tolist() == runs[0]["travel_time"].tolist(), base.name

