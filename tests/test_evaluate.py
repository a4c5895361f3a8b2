"""Tests for evaluate.py: the §4.4 metrics on hand-checkable cases, the proto-plan ablation of
§5.2.1 (Eqs. 9-11), the zero-shot test of §5.3, the GIF, and one-line errors for bad input.

Eq. 7 by hand: a learner that crosses on its T-th decision collects -5 on each of its first T-1
steps and +50 on the last, i.e. 55 - 5T. With 3 learners that all cross, an episode's R is
165 - 5 (T_1 + T_2 + T_3), and since ATT averages the 3 travel times of every episode,
mean R = 165 - 15 ATT exactly.
"""
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import env as E
import evaluate
import scenarios as S
import train
from maps import Master, Worker
from tools import rule as R

REPO = Path(__file__).resolve().parent.parent
# s01 at 0 deg and s03 at 0 deg: the rule crosses all 3 learners, always-accelerate crashes
TWO_CONFIGURATIONS = [c for c in S.configurations() if c.name in ("s01-r0", "s04-r0")]   # the rule policy solves both
METRICS = {"episodes", "learners", "success_rate", "collision_rate", "collisions", "timeouts",
           "mean_reward", "episode_rewards", "avg_travel_time"}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A smoke-trained run folder (train.py --preset smoke), shared read-only."""
    out = tmp_path_factory.mktemp("run")
    train.train(train.Config(**train.PRESETS["smoke"], out=str(out)))
    return out


def run_json(argv, capsys):
    assert evaluate.main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def error_line(argv, capsys):
    """Run evaluate.main on bad input; return its one error line, checking the exit code (2) and
    that the line is the whole of stderr (tests/test_cli.py runs the same from a shell)."""
    with pytest.raises(SystemExit) as exit_:
        evaluate.main(argv)
    captured = capsys.readouterr()
    assert exit_.value.code == 2 and captured.out == "", captured
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and captured.err.endswith("\n"), captured.err
    return lines[0]


# --- the metrics of §4.4 ------------------------------------------------------------------------------
def test_rule_policy_crosses_every_learner_so_sr_is_1_and_mean_r_is_165_minus_15_att():
    """SR = share of episodes where every learner crossed with no collision (§4.4); the rule
    solves every configuration (tools/generator.py's filter table, §4.2.2). R and ATT then obey the module docstring's
    identity mean R = 165 - 15 ATT (Eq. 7)."""
    env = E.IntersectionEnv(TWO_CONFIGURATIONS, 3)
    m = evaluate.evaluate(env, R.rule_policy, episodes=4, seed=0)
    assert m.keys() == METRICS
    assert (m["episodes"], m["learners"]) == (4, 3)
    assert (m["success_rate"], m["collision_rate"], m["collisions"], m["timeouts"]) == (1.0, 0.0, 0, 0)
    assert m["mean_reward"] == pytest.approx(165 - 15 * m["avg_travel_time"], abs=1e-9)
    assert len(m["episode_rewards"]) == 4 and np.mean(m["episode_rewards"]) == pytest.approx(m["mean_reward"])


def test_always_accelerate_collides_in_every_episode_of_the_same_configurations():
    """Non-triviality (§4.2.2): on these configurations flooring it crashes, so collisions equal
    episodes, SR = 0 and CR = 1 - SR = 1, with no time-outs."""
    env = E.IntersectionEnv(TWO_CONFIGURATIONS, 3)
    m = evaluate.evaluate(env, R.always_accelerate, episodes=4, seed=0)
    assert (m["collisions"], m["success_rate"], m["collision_rate"], m["timeouts"]) == (4, 0.0, 1.0, 0)
    assert m["mean_reward"] <= -300 + 3 * 50      # at least one -300 (Eq. 7), at most three +50s


@pytest.mark.slow
def test_trained_run_prints_one_json_object_with_the_section_4_4_metrics(run_dir, capsys, recount):
    """`evaluate.py RUN_DIR --json` rebuilds the networks from checkpoint.pt alone
    and reports SR, CR, collisions, time-outs, R and ATT: exactly what the Eq. 7 rewards of the
    same episodes recount (conftest.py), so every failure is a collision or a time-out."""
    m = run_json([str(run_dir), "--episodes", "3"], capsys)
    assert m.keys() == METRICS
    _, policy = evaluate.load_policy(str(run_dir))
    assert json.dumps(m) == json.dumps(recount(E.IntersectionEnv(S.configurations(), 3), policy, 3, 0))
    assert round(m["success_rate"] * 3) + m["collisions"] + m["timeouts"] == 3


@pytest.mark.slow
def test_five_learners_run_zero_shot_on_the_three_learner_run(run_dir, capsys, recount):
    """§5.3: the 3-learner model drives all 5 vehicles without fine-tuning; the Master's input
    is sized for N_max = 5 from the start (§3.7.1), so only k changes. --learners 5 leaves no
    background traffic, the policy gets five rows of kinematics each step, and R sums Eq. 7 over
    all five learners (the recount); the same episodes with 3 learners score otherwise."""
    m = run_json([str(run_dir), "--episodes", "2", "--learners", "5"], capsys)
    _, policy = evaluate.load_policy(str(run_dir))
    env = E.IntersectionEnv(S.configurations(), 5)
    assert m == json.loads(evaluate.as_json(recount(env, policy, 2, 0)))     # as --json prints it (NaN: null)
    assert len(env.learners) == len(env.cars) == 5               # every vehicle learns
    m3 = run_json([str(run_dir), "--episodes", "2"], capsys)
    assert m3["episode_rewards"] != m["episode_rewards"]


@pytest.mark.slow
def test_gif_option_writes_an_animated_gif_of_the_first_episode(run_dir, tmp_path, capsys):
    """--gif renders the first evaluation episode: one frame at reset and 5 per decision
    (env.record_episode), so a T-step episode has 1 + 5 T frames; T from replaying it."""
    path = tmp_path / "episode.gif"
    run_json([str(run_dir), "--episodes", "1", "--gif", str(path)], capsys)
    _, policy = evaluate.load_policy(str(run_dir))
    env = E.IntersectionEnv(S.configurations(), 3)
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs, env))
        done = terminated or truncated
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames == 1 + 5 * info["steps"]


# --- the proto-plan at inference (§5.2.1, Eqs. 9-11) ----------------------------------------------------
class CapturingWorker:
    """Stands in for the Worker: records each (k, 4 + d) input and always decelerates."""

    observe = Worker.observe    # the paper's rows (Eq. 4): no s^M in its input

    def __init__(self):
        self.inputs = []

    def act(self, obs, deterministic=False):
        assert deterministic                     # evaluation is deterministic (§4.2.4)
        self.inputs.append(obs.clone())
        return torch.zeros(len(obs), dtype=torch.long), None, None


@pytest.fixture
def master_and_obs():
    """A Master whose tanh mean is far from 0 (output biases 0.5, -0.5, 1, -1) and a reset env."""
    torch.manual_seed(0)
    master = Master(proto_dim=4)
    with torch.no_grad():
        master.policy_net[-2].bias.copy_(torch.tensor([0.5, -0.5, 1.0, -1.0]))
    env = E.IntersectionEnv(TWO_CONFIGURATIONS, 3)
    obs, _ = env.reset(seed=0)
    return master, obs, env


def feed(proto, master, obs, env, steps=3):
    worker = CapturingWorker()
    policy = evaluate.maps_policy(master, worker, proto, np.random.default_rng(0))
    for _ in range(steps):
        assert policy(obs, env).shape == (3,)
    for x in worker.inputs:                     # Eq. 4: own kinematics first, then z for everyone
        assert torch.equal(x[:, :4], torch.as_tensor(obs["workers"]))
        assert torch.equal(x[:, 4:], x[:1, 4:].expand(3, 4))
    return torch.stack([x[0, 4:] for x in worker.inputs])     # (steps, d)


def test_proto_trained_feeds_the_workers_the_masters_tanh_mean(master_and_obs):
    """Eq. 9 / eq:proto_trained: z = the Master's deterministic output, tanh of its last layer."""
    master, obs, env = master_and_obs
    z = feed("trained", master, obs, env)
    mean = master(torch.as_tensor(obs["master"])).detach()
    assert torch.equal(z, mean.expand(3, 4))
    assert (mean.abs() > 0.3).all()              # far from the zero ablation


def test_proto_zero_feeds_the_workers_a_zero_z(master_and_obs):
    """Eq. 11: z = 0 in every step, whatever the Master says."""
    z = feed("zero", *master_and_obs)
    assert torch.equal(z, torch.zeros(3, 4))


def test_proto_random_feeds_the_workers_a_fresh_uniform_z_each_step(master_and_obs):
    """Eq. 10: z ~ U(-1, 1)^d, drawn anew every step, independent of the state."""
    master, obs, env = master_and_obs
    z = feed("random", master, obs, env)
    assert ((z >= -1) & (z <= 1)).all()
    assert len({tuple(row.tolist()) for row in z}) == 3          # a new draw per step, same obs
    assert not torch.allclose(z[0], master(torch.as_tensor(obs["master"])).detach())


# --- bad input: one line, non-zero exit, no traceback ----------------------------------------------------
def test_missing_run_folder_is_one_error_line(tmp_path, capsys):
    line = error_line([str(tmp_path / "nope"), "--episodes", "1"], capsys)
    assert line == f"error: no checkpoint at {tmp_path / 'nope' / 'checkpoint.pt'}"


@pytest.mark.slow
@pytest.mark.parametrize("case", ["missing run folder", "not a checkpoint", "bad argument"])
def test_bad_input_from_a_shell_is_one_error_line_on_stderr_and_no_traceback(case, tmp_path):
    """The same as `python evaluate.py ...` in a shell, where a traceback would really show: a
    missing or unusable checkpoint and a bad argument alike exit 2, and the whole of stderr is
    the one error line (one style, no usage block)."""
    (tmp_path / "checkpoint.pt").write_text("garbage\n")
    argv, line = {
        "missing run folder": ([str(tmp_path / "nope")], f"error: no checkpoint at {tmp_path / 'nope' / 'checkpoint.pt'}"),
        "not a checkpoint": ([str(tmp_path)],
                             f"error: {tmp_path / 'checkpoint.pt'} is not a usable MAPS checkpoint: UnpicklingError"),
        "bad argument": (["--rule", "--episodes", "0"], "error: argument --episodes: must be >= 1, got 0"),
    }[case]
    proc = subprocess.run([sys.executable, "evaluate.py", *argv], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert (proc.returncode, proc.stdout, proc.stderr) == (2, "", line + "\n")


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "0"], "argument --episodes: must be >= 1, got 0"),
    (["--learners", "6"], "argument --learners: must be in [1, 5], got 6"),
    (["--learners", "0"], "argument --learners: must be in [1, 5], got 0"),
    (["--proto", "half"], "argument --proto: invalid choice: 'half'"),
])
def test_bad_evaluate_arguments_give_one_argparse_error_line(argv, message, capsys):
    assert message in error_line(["--rule", *argv], capsys)


@pytest.mark.slow
def test_checkpoint_whose_sizes_do_not_match_its_config_is_one_error_line(run_dir, tmp_path, capsys):
    """A checkpoint trained with d = 4 whose config claims d = 2: the networks rebuilt from the
    config cannot take the weights."""
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    state["config"]["proto_dim"] = 2
    torch.save(state, tmp_path / "checkpoint.pt")
    line = error_line([str(tmp_path), "--episodes", "1"], capsys)
    assert line.startswith(f"error: {tmp_path / 'checkpoint.pt'} is not a usable MAPS checkpoint: ")
    assert "size mismatch" in line


def test_a_file_that_is_not_a_checkpoint_is_one_error_line(tmp_path, capsys):
    """A checkpoint.pt that is not a torch file at all (not even a truncated zip)."""
    (tmp_path / "checkpoint.pt").write_text("garbage\n")
    assert "is not a usable MAPS checkpoint" in error_line([str(tmp_path), "--episodes", "1"], capsys)


def vehicle(approach="N", distance=10, turn="left", learner=True):
    return {"approach": approach, "distance": distance, "turn": turn, "learner": learner}


@pytest.mark.parametrize("scenarios, message", [
    ([{"name": "bad-approach", "vehicles": [vehicle(approach="Q")]}],
     "scenario 'bad-approach', vehicle 0: approach must be one of N, E, S, W, got 'Q'"),
    ([{"name": "too-far", "vehicles": [vehicle(), vehicle("S", 80)]}],
     "scenario 'too-far', vehicle 1: distance must be in 0..75 m"),            # §4.2.3: 0-75 m
    ([{"name": "no-turn", "vehicles": [{"approach": "N", "distance": 10, "learner": True}]}],
     "scenario 'no-turn', vehicle 0: field 'turn' missing"),
    ([{"name": "two-cars", "vehicles": [vehicle(), vehicle("S")]}],
     "3 learners (the rule's default): some scenarios have fewer vehicles"),
])
def test_bad_scenarios_file_gives_one_error_line_naming_the_scenario(scenarios, message, tmp_path, capsys):
    path = tmp_path / "scenarios.json"
    path.write_text(json.dumps(scenarios))
    assert message in error_line(["--rule", "--scenarios", str(path)], capsys)


def test_scenarios_file_that_is_not_json_gives_one_error_line(tmp_path, capsys):
    path = tmp_path / "scenarios.json"
    path.write_text("[{")
    assert f"{path}: cannot read scenarios" in error_line(["--rule", "--scenarios", str(path)], capsys)


@pytest.mark.slow
def test_the_committed_pretrained_run_prints_the_readmes_table_and_drives_far_better_than_untrained_networks(capsys):
    """`python evaluate.py` with no argument evaluates pretrained/: it loads with weights_only and
    prints exactly the table of the README's "Try it" block (played here with --sim vector, which
    gives highway-env's numbers: test_vector_sim_gives_highways_metrics_on_the_pretrained_networks).
    Its weights really drive: on these 100 episodes (seed 0) of the 72, every one of which needs
    coordination, untrained networks of the same config solve 0 to 5 (init seeds 0-5) and
    always-accelerate none; SR >= 0.3 sits well above that."""
    assert evaluate.main(["--sim", "vector"]) == 0
    out = capsys.readouterr().out
    assert out == re.search(r"```\n\$ python evaluate.py\n(.*?)```", (REPO / "README.md").read_text(), re.S).group(1)
    row = out.splitlines()[1].split()                 # ... episodes SR CR collisions timeouts R ATT
    episodes, sr, collisions, timeouts = int(row[-7]), float(row[-6][:-1]) / 100, int(row[-4]), int(row[-3])
    assert episodes == 100 and sr >= 0.3 and round(sr * 100) + collisions + timeouts == 100


@pytest.mark.slow
def test_a_baseline_run_folder_evaluates_like_maps_and_refuses_a_proto_plan(tmp_path, capsys, recount):
    """evaluate.py reads config.json's "algo": a QMIXwD run folder gives the same table as MAPS;
    it has no proto-plan, so --proto zero is one error line."""
    from baselines import qmixwd
    out = tmp_path / "q"
    qmixwd.main(["--episodes", "2", "--demo-episodes", "2", "--out", str(out), "--no-progress"])
    capsys.readouterr()
    m = run_json([str(out), "--episodes", "2"], capsys)
    assert m.keys() == METRICS and m["learners"] == 3
    _, policy = qmixwd.load_policy(str(out))          # the QMIXwD greedy policy, not a MAPS one
    assert m == json.loads(evaluate.as_json(recount(E.IntersectionEnv(S.configurations(), 3), policy, 2, 0)))
    assert "has no proto-plan" in error_line([str(out), "--proto", "zero"], capsys)


def test_json_gives_null_for_the_travel_time_when_no_learner_crossed(monkeypatch, capsys):
    """With every learner braking throughout, nobody crosses, so ATT is no
    number; --json prints null there (NaN is not JSON: a strict parser refuses it)."""
    monkeypatch.setattr(R, "rule_policy", lambda obs, env: np.full(env.n_learners, E.DECELERATE))
    assert evaluate.main(["--rule", "--episodes", "1", "--json"]) == 0

    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")
    m = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert m["avg_travel_time"] is None and m["success_rate"] == 0.0 and m["collisions"] + m["timeouts"] == 1


# --- the privileged planner and each configuration once -----------------------------------
PAIR = [  # two generated configurations, written out here so the test does not depend on a split's file
    {"name": "g1000-000051", "vehicles": [
        {"approach": "E", "distance": 74.3, "turn": "left", "learner": True},
        {"approach": "W", "distance": 34.2, "turn": "straight", "learner": True},
        {"approach": "S", "distance": 63.1, "turn": "left", "learner": True},
        {"approach": "E", "distance": 6.3, "turn": "straight", "learner": False},
        {"approach": "N", "distance": 53.0, "turn": "straight", "learner": False}]},
    {"name": "g1000-000007", "vehicles": [
        {"approach": "E", "distance": 16.1, "turn": "straight", "learner": True},
        {"approach": "W", "distance": 70.7, "turn": "right", "learner": True},
        {"approach": "E", "distance": 58.5, "turn": "left", "learner": True},
        {"approach": "W", "distance": 60.5, "turn": "straight", "learner": False},
        {"approach": "N", "distance": 43.6, "turn": "left", "learner": False}]},
]


def split_pair(tmp_path):
    """Two configurations as a scenario file, in this order: g1000-000051, where the rule policy
    collides and the planner crosses all three learners (travel times 6, 4, 5), then g1000-000007
    (both succeed; the planner in 3, 5, 6)."""
    path = tmp_path / "pair.json"
    path.write_text(json.dumps(PAIR))
    return path


def test_each_plays_every_configuration_once_in_file_order(tmp_path):
    """each=True: episode n is scenario n of the file, whatever `episodes` and `seed` say; the
    default (uniform draws with a seed) may repeat one and skip another."""
    scenarios = S.load_scenarios(split_pair(tmp_path)) * 2         # 4 configurations: a, b, a, b
    env = E.IntersectionEnv(scenarios, 3)
    seen = []

    def spy(obs, env):
        if env.steps == 0:
            seen.append(env.scenario.name)
        return R.always_accelerate(obs, env)
    m = evaluate.evaluate(env, spy, 100, 7, each=True)
    assert m["episodes"] == 4 and seen == ["g1000-000051", "g1000-000007"] * 2
    seen.clear()
    evaluate.evaluate(env, spy, 4, 0)
    assert len(seen) == 4 and seen != ["g1000-000051", "g1000-000007"] * 2    # seed 0's draws: another order


@pytest.mark.slow
def test_planner_option_evaluates_the_planner_each_once_where_the_rule_collides(tmp_path, capsys):
    """`evaluate.py --planner --scenarios FILE --each`: the planner solves both configurations
    (ATT (6 + 4 + 5 + 3 + 5 + 6) / 6 = 29 / 6; R by Eq. 7: 6 * 55 - 5 * 29 = 185 over the 2 episodes), the
    rule policy collides in the first; the same file played each once by both."""
    path = str(split_pair(tmp_path))
    m = run_json(["--planner", "--scenarios", path, "--each"], capsys)
    assert (m["episodes"], m["success_rate"], m["collisions"]) == (2, 1.0, 0)
    assert m["avg_travel_time"] == pytest.approx(29 / 6) and m["mean_reward"] == pytest.approx(185 / 2)
    rule = run_json(["--rule", "--scenarios", path, "--each"], capsys)
    assert (rule["episodes"], rule["success_rate"], rule["collisions"]) == (2, 0.5, 1)


@pytest.mark.parametrize("argv, message", [
    (["--rule", "--each", "--episodes", "5"], "--each plays every configuration once: drop --episodes"),
    (["--rule", "--planner"], "argument --planner: not allowed with argument --rule"),
])
def test_each_with_episodes_and_rule_with_planner_are_one_error_line(argv, message, capsys):
    assert message in error_line(argv, capsys)


# --- the vector env (--sim vector) ----------------------------------------------------------------
@pytest.mark.slow
def test_vector_sim_gives_highways_metrics_on_the_pretrained_networks(capsys):
    """--sim vector plays the same episodes in lockstep on vector_env.py (bit-identical physics,
    the networks run row by row): every metric and every episode's reward equals --sim highway's,
    for the run's 3 learners (20 draws, a collision among them) and the zero-shot 5 (§5.3)."""
    runs = []
    for extra in (["--episodes", "20"], ["--episodes", "6", "--learners", "5"]):
        runs.append(run_json(extra, capsys))
        assert run_json([*extra, "--sim", "vector"], capsys) == runs[-1]
    assert runs[0]["collisions"] > 0 and runs[1]["learners"] == 5


def test_vector_sim_falls_back_to_highway_where_this_machine_rounds_differently(monkeypatch, capsys):
    """Where the start-up check finds the vector env differs from highway-env (another CPU or
    numeric build), the numbers still come from highway-env, and stderr says so."""
    monkeypatch.setattr(evaluate.V, "check_against_highway", lambda *args, **kwargs: False)
    assert evaluate.main(["--episodes", "3", "--json", "--sim", "vector"]) == 0
    captured = capsys.readouterr()
    assert "evaluating on highway-env instead" in captured.err
    assert json.loads(captured.out) == run_json(["--episodes", "3"], capsys)


@pytest.mark.slow
@pytest.mark.parametrize("reference", ["--rule", "--planner"])
def test_vector_sim_gives_the_privileged_references_highways_metrics(reference, capsys):
    """The rule policy reads each row's highway-env view (vector_env.highway_view), the planner
    searches every row in one batch (planner.vector_policy): on 8 draws of the 72, the same
    metrics and episode rewards as on highway-env."""
    argv = [reference, "--episodes", "8"]
    assert run_json([*argv, "--sim", "vector"], capsys) == run_json(argv, capsys)


def test_vector_sim_refuses_what_it_cannot_play_exactly(capsys):
    assert "--sim vector: --proto random draws z in episode order" in error_line(["--proto", "random", "--sim", "vector"],
                                                                               capsys)
