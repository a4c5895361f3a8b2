"""How often waiting policies reach highway-env's low-speed steering instability, and does it matter?

    python benchmarks/low_speed_steering.py      # ~5-10 CPU minutes

highway-env's lateral controller divides by the speed (ControlledVehicle.steering_control: the
lateral speed command over not_zero(speed), and the heading-rate command times LENGTH / 2 over
it), so below ~0.2 m/s a nearly stopped car's heading error flips sign and grows until the
steering sits at its +-60 deg limit. env.py lets the target speed reach 0 m/s (its SPEED_RANGE;
the authors' code floors it at 5 m/s), so a policy that waits can get there.

Measured per policy, k = 3, over the learners of each episode, at every decision's end: how many
ever drop below SLOW = 0.2 m/s, how many of those point more than 10 deg off their lane while
that slow, and the largest such heading error. Then the same episodes again with the instability
removed (the steering held straight while the car is below SLOW, the counterfactual) and the
outcomes (success / collision / timeout, and the step) compared episode by episode. Policies: the
pretrained MAPS networks (pretrained/) on the 72 and the test split, the rule policy and the
privileged planner on the 72 (they read highway-env's vehicles, so they play on env.IntersectionEnv),
and seeded open-loop random actions that mostly decelerate (P(accelerate) = 0.2) on the 72 and
the test split, 3 seeds.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repo root

import contextlib  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from highway_env.vehicle.controller import ControlledVehicle  # noqa: E402

import env as E  # noqa: E402
import evaluate  # noqa: E402
import scenarios as S  # noqa: E402
import vector_env as V  # noqa: E402
from tools import planner  # noqa: E402
from tools.rule import rule_policy  # noqa: E402

SLOW = 0.2            # [m/s]
OFF_LANE = np.radians(10)
K = 3
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@contextlib.contextmanager
def straight_wheels_when_slow():
    """The counterfactual: below SLOW the steering is 0, in both sims."""
    act, steering_control = V.act, ControlledVehicle.steering_control

    def vector_act(lane, x, y, heading, speed, target_speed):
        lane, steering, acceleration = act(lane, x, y, heading, speed, target_speed)
        return lane, np.where(speed < SLOW, 0.0, steering), acceleration

    V.act = vector_act
    ControlledVehicle.steering_control = lambda self, index: 0.0 if self.speed < SLOW else steering_control(self, index)
    try:
        yield
    finally:
        V.act, ControlledVehicle.steering_control = act, steering_control


def heading_error(lane, x, y, heading):
    longitudinal, _ = V.local_coordinates(lane, x, y)
    return np.abs(V.wrap_to_pi(heading - V.heading_at(lane, longitudinal)))


def play_vector(scenarios, policy):
    """(outcomes, slow (B, 5) bool, worst heading error while slow (B, 5) [rad], learner mask)."""
    venv = V.VectorIntersectionEnv(scenarios, K, len(scenarios), autoreset_mode=V.AutoresetMode.DISABLED)
    obs, info = venv.reset(options={"scenarios": scenarios})
    slow, worst = np.zeros(venv.x.shape, bool), np.zeros(venv.x.shape)
    while venv.running.any():
        obs, _, _, _, info = venv.step(policy(obs, venv))
        on_slow = venv.on_road & (venv.speed < SLOW)
        error = heading_error(venv.lane.ravel(), venv.x.ravel(), venv.y.ravel(), venv.heading.ravel()).reshape(venv.x.shape)
        slow |= on_slow
        worst = np.where(on_slow, np.maximum(worst, error), worst)
    outcomes = [outcome(info["success"][b], info["collision"][b], info["steps"][b]) for b in range(len(scenarios))]
    return outcomes, slow[venv.learner], worst[venv.learner]


def play_highway(scenarios, policy):
    env = E.IntersectionEnv(scenarios, K)
    outcomes, slow, worst = [], [], []
    for scenario in scenarios:
        obs, info = env.reset(options={"scenario": scenario})
        was_slow, error, done = np.zeros(K, bool), np.zeros(K), False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, env))
            done = terminated or truncated
            for i, car in enumerate(env.learners):
                body = car.body
                if car.on_road and body.speed < SLOW:
                    lane = body.lane
                    was_slow[i] = True
                    angle = abs(V.wrap_to_pi(body.heading - lane.heading_at(lane.local_coordinates(body.position)[0])))
                    error[i] = max(error[i], angle)
        outcomes.append(outcome(info["success"], info["collision"], info["steps"]))
        slow.extend(was_slow)
        worst.extend(error)
    return outcomes, np.array(slow), np.array(worst)


def outcome(success, collision, steps):
    return ("success" if success else "collision" if collision else "timeout", int(steps))


def main():
    torch.set_num_threads(1)
    configs, test = S.configurations(), S.load_scenarios(os.path.join(ROOT, "splits", "test.json"))
    _, maps = evaluate.load_policy(evaluate.PRETRAINED)
    cases = [("MAPS pretrained, the 72", play_vector, configs, V.row_by_row(maps)),
             ("MAPS pretrained, test split", play_vector, test, V.row_by_row(maps)),
             ("rule policy, the 72", play_highway, configs, rule_policy),
             ("privileged planner, the 72", play_highway, configs, planner.planner_policy)]
    for seed in range(3):
        for name, scenarios in (("the 72", configs), ("test split", test)):
            actions = (np.random.default_rng(seed).random((len(scenarios), E.MAX_STEPS, K)) < 0.2).astype(int)
            rows = np.arange(len(scenarios))
            cases.append((f"open loop, mostly decelerate, seed {seed}, {name}", play_vector, scenarios,
                          lambda obs, venv, a=actions, b=rows: a[b, np.minimum(venv.steps, E.MAX_STEPS - 1)]))
    print(f"k = {K}; slow: below {SLOW} m/s at a decision's end; off lane: heading error > 10 deg while slow\n")
    print("| policy | episodes | learners | ever slow | slow and off lane | worst heading error while slow [deg] "
          "| outcomes changed by straight wheels when slow | success / collision / timeout |")
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    start = time.process_time()
    for name, play, scenarios, policy in cases:
        outcomes, slow, worst = play(scenarios, policy)
        with straight_wheels_when_slow():
            counterfactual, _, _ = play(scenarios, policy)
        changed = sum(a != b for a, b in zip(outcomes, counterfactual))
        counts = "/".join(str(sum(o[0] == kind for o in outcomes)) for kind in ("success", "collision", "timeout"))
        after = "/".join(str(sum(o[0] == kind for o in counterfactual)) for kind in ("success", "collision", "timeout"))
        print(f"| {name} | {len(scenarios)} | {len(slow)} | {slow.sum()} | {(worst > OFF_LANE).sum()} | "
              f"{np.degrees(worst.max()):.1f} | {changed} ({sum(a[0] != b[0] for a, b in zip(outcomes, counterfactual))} "
              f"in kind) | {counts} -> {after} |", flush=True)
    print(f"\nCPU {time.process_time() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
