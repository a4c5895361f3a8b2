"""The tools that make and check the configurations, and the privileged reference policies.

They sit above the core modules (maps, ppo, env, vector_env, scenarios, train, evaluate), which
never import them at module level: scenarios.py holds the 72 as a frozen table, and what drew
them and decides that each needs coordination is here; evaluate.py loads the rule policy or the
planner only for --rule or --planner. The tools import the root modules (env, vector_env,
scenarios, cli), research/, baselines/ and the tests import the tools. None of them is the
paper's method.

    tools/generator.py     `python -m tools.generator`: draws configurations and keeps those that
                           need coordination (the 72's bases, the splits), the filter table of a
                           set, canonical forms (one configuration under another name)
    tools/coordination.py  §4.2.2 made checkable: the simple behaviours, each vehicle's plans
                           driven alone, the joint plan search and its replay
    tools/planner.py       the privileged receding-horizon planner: the search oracle, the
                           reference row and a teacher
    tools/rule.py          the rule-based reference policy (privileged, centralized)
"""
