"""Every vehicle's route observed (ours; a diagnostic, not the paper's observation: lever g of
docs/levers.md).

With --route-obs each vehicle's observed features are [x, y, vx, vy, straight, left, right], its
kinematics and its turn as a one-hot over env.TURNS, in s^M (N_MAX slots of 7) and in each
Worker's own state ((k, 7)). The paper's observation holds no route, while the rule policy and
the planner know every vehicle's; this tests whether that bounds generalization. RouteEnv and
RouteVectorEnv are env.py's and vector_env.py's envs with the route appended to each vehicle's
features; everything else, the physics included, is theirs.
"""
import numpy as np

import env as E
import vector_env as V

N_ROUTE_FEATURES = E.N_KINEMATICS + len(E.TURNS)   # 7: the kinematics and the turn's one-hot


def observed_features(route_obs=False):
    """How many features each vehicle's observation has: 4 (the paper's), or 7 with the route."""
    return N_ROUTE_FEATURES if route_obs else E.N_KINEMATICS


class RouteEnv(E.IntersectionEnv):
    """env.IntersectionEnv observing every vehicle's route."""
    features = N_ROUTE_FEATURES

    def features_of(self, car):
        return super().features_of(car) + [float(car.turn == turn) for turn in E.TURNS]


class RouteVectorEnv(V.VectorIntersectionEnv):
    """vector_env.VectorIntersectionEnv observing every vehicle's route, as RouteEnv does."""
    features = N_ROUTE_FEATURES

    def _features(self):
        route = np.stack([(self.turn == t).astype(float) for t in range(len(E.TURNS))], -1)   # (B, 5, 3)
        return np.concatenate([super()._features(), route], -1)


ENVS = (RouteEnv, RouteVectorEnv)     # the pair, as vector_env.lockstep and check_against_highway take it


def observing(route_obs):
    """(highway-env class, vector env class) of a run that observes routes, or does not."""
    return ENVS if route_obs else (E.IntersectionEnv, V.VectorIntersectionEnv)
