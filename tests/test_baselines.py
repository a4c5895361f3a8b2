"""Tests for baselines/: QMIXwD's mixer, margin loss and TD(lambda) targets, VN-MADDPG's
Gumbel-softmax and prioritized replay, the episode arrays both learn from, a smoke run of each
that evaluate.evaluate can read (MAPS §4.3, Table 2), and train.py's contract for both: Ctrl-C
keeps a checkpoint, --resume gives the numbers of a run never interrupted, a finished run is not
overwritten without --force, a non-finite loss stops the run."""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import env as E
import evaluate
import scenarios as S
import vector_env as V
from baselines import qmixwd, vn_maddpg
from baselines.common import greedy_policy, play_episode
from conftest import assert_same
from tools.coordination import run_episode
from tools.rule import rule_policy

REPO = Path(__file__).resolve().parent.parent
# the columns of every method's episodes.csv (train.py's), so evaluate.py and Fig. 4 read them alike
EPISODES_CSV = ["episode", "phase", "cycle", "scenario", "success", "collision", "reward", "master_reward",
                "travel_time", "steps"]


# --- QMIXwD ------------------------------------------------------------------------------------------
def test_mixer_is_monotonic_in_every_agent_q():
    """QMIX Eq. 5: dQ_tot/dQ_i >= 0 for every agent, on random utilities and states."""
    torch.manual_seed(0)
    mixer = qmixwd.Mixer(n_agents=3, state_dim=20)
    qs = (10 * torch.randn(512, 3)).requires_grad_()
    q_tot = mixer(qs, torch.randn(512, 20))
    (grad,) = torch.autograd.grad(q_tot.sum(), qs)      # row b holds dQ_tot(b) / dq(b, i)
    assert (grad >= 0).all()
    assert (grad > 0).any()


def test_large_margin_loss_on_a_hand_computed_example():
    """DQfD Eq. 2 with margin 0.8: max_a [Q(a) + l(a_E, a)] - Q(a_E).
    Q = (1.0, 1.5): a_E = 0 gives max(1.0, 2.3) - 1.0 = 1.3; a_E = 1 gives max(1.8, 1.5) - 1.5 = 0.3.
    Q = (2.0, 0.0): a_E = 0 gives max(2.0, 0.8) - 2.0 = 0 (already by more than the margin);
    a_E = 1 gives max(2.8, 0.0) - 0.0 = 2.8."""
    q = torch.tensor([[1.0, 1.5], [2.0, 0.0]])
    assert torch.allclose(qmixwd.large_margin_loss(q, torch.tensor([0, 0]), 0.8), torch.tensor([1.3, 0.0]))
    assert torch.allclose(qmixwd.large_margin_loss(q, torch.tensor([1, 1]), 0.8), torch.tensor([0.3, 2.8]))


def naive_lambda_return(r, v, t, L, gamma, lam):
    """G_t^lambda from its definition (Sutton & Barto Eq. 12.3, episodic form): (1 - lam) sum_n
    lam^(n-1) G_t^(n) over n < L - t, plus lam^(L-t-1) G_t^(L-t), with the n-step returns
    G_t^(n) = sum_l gamma^l r_(t+l) + gamma^n v[t+n]; v[L] is the bootstrap (0 if terminal)."""
    def n_step(n):
        return sum(gamma ** l * r[t + l] for l in range(n)) + gamma ** n * v[t + n]
    return (1 - lam) * sum(lam ** (n - 1) * n_step(n) for n in range(1, L - t)) + lam ** (L - t - 1) * n_step(L - t)


def test_td_lambda_targets_match_the_definition():
    """Padded episodes: one terminated early, one truncated early, one terminated at the last slot."""
    torch.manual_seed(0)
    T, gamma, lam = 6, 0.9, 0.6
    lengths, terminated = [3, 4, 6], [True, False, True]
    rewards, target_q = torch.randn(3, T), torch.randn(3, T + 1)
    filled, terminal = torch.zeros(3, T), torch.zeros(3, T)
    for b, (L, term) in enumerate(zip(lengths, terminated)):
        filled[b, :L] = 1
        terminal[b, L - 1] = float(term)
        rewards[b, L:] = 0
    out = qmixwd.td_lambda_targets(rewards, terminal, filled, target_q, gamma, lam)
    for b, (L, term) in enumerate(zip(lengths, terminated)):
        v = target_q[b].tolist()
        v[L] = 0.0 if term else v[L]
        for t in range(L):
            assert out[b, t].item() == pytest.approx(naive_lambda_return(rewards[b].tolist(), v, t, L, gamma, lam), abs=1e-5)
        assert (out[b, L:] == 0).all()


# --- VN-MADDPG ---------------------------------------------------------------------------------------------
def test_gumbel_softmax_is_one_hot_forward_with_gradients_backward():
    torch.manual_seed(0)
    logits = torch.randn(64, 2, requires_grad=True)
    y = vn_maddpg.gumbel_softmax(logits)
    assert torch.allclose(y.sum(-1), torch.ones(64))
    assert torch.allclose(y, y.round(), atol=1e-6)           # every row one-hot
    (y * torch.tensor([1.0, -2.0])).sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0


def test_gumbel_softmax_samples_the_softmax():
    """Gumbel-max: argmax(logits + g) ~ softmax(logits); logits (0, log 3) give P(1) = 0.75."""
    torch.manual_seed(0)
    y = vn_maddpg.gumbel_softmax(torch.tensor([0.0, math.log(3.0)]).expand(20000, 2))
    assert y[:, 1].mean().item() == pytest.approx(0.75, abs=0.01)


def tiny_replay(alpha):
    replay = vn_maddpg.PrioritizedReplay(4, {"x": ((), np.float32)}, alpha, eps=0.0)
    for x in range(4):
        replay.add({"x": x})
    return replay


def test_prioritized_replay_samples_in_proportion_to_priority():
    """Priorities 1, 2, 3, 4 with alpha = 1: P = 0.1, 0.2, 0.3, 0.4 (Schaul et al. Eq. 1)."""
    replay = tiny_replay(alpha=1.0)
    replay.update_priorities(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    idx, batch, _ = replay.sample(40000, 1.0, np.random.default_rng(0))
    assert np.allclose(np.bincount(idx, minlength=4) / 40000, [0.1, 0.2, 0.3, 0.4], atol=0.01)
    assert np.array_equal(batch["x"].numpy(), idx.astype(np.float32))     # the data of the sampled rows
    replay.add({"x": 9.0})                      # a new transition gets the largest priority so far
    assert replay.priorities[0] == 4.0


def test_prioritized_replay_importance_weights_by_hand():
    """Priorities 1, 4 with alpha = 0.5: p^alpha = 1, 2, so P = 1/3, 2/3. With beta = 0.5 and N = 2,
    w = (N P)^-beta = (2/3)^-0.5 = 1.2247 and (4/3)^-0.5 = 0.8660; divided by the max: 1, 0.7071."""
    replay = vn_maddpg.PrioritizedReplay(2, {"x": ((), np.float32)}, alpha=0.5, eps=0.0)
    replay.add({"x": 0})
    replay.add({"x": 1})
    replay.update_priorities(np.array([0, 1]), np.array([1.0, 4.0]))
    assert np.allclose(replay.probabilities(), [1 / 3, 2 / 3])
    idx, _, w = replay.sample(100, 0.5, np.random.default_rng(0))
    expected = np.where(idx == 0, 1.0, math.sqrt(0.5))
    assert np.allclose(w.numpy(), expected, atol=1e-6)


# --- the episode arrays ------------------------------------------------------------------------------------
def test_play_episode_masks_finished_learners():
    """The rule policy crosses every learner of s01-r0 (a configuration it solves): each path ends
    (done) once, and a learner earns rewards only while alive; at the end nobody is alive (a
    terminated episode)."""
    env = V.VectorIntersectionEnv([S.configurations()[0]], 3, 1, autoreset_mode=V.AutoresetMode.DISABLED)
    ep = play_episode(env, lambda obs: rule_policy(obs, V.highway_view(env, 0)))
    T = len(ep["actions"])
    assert ep["state"].shape == (T + 1, 20) and ep["obs"].shape == (T + 1, 3, 4) and ep["alive"].shape == (T + 1, 3)
    assert ep["terminated"] and ep["stats"]["success"] == 1
    assert (ep["done"].sum(0) == 1).all()
    assert (ep["rewards"][ep["alive"][:-1] == 0] == 0).all()
    assert (ep["rewards"][ep["done"] == 1] == E.R_SUCCESS).all()
    assert not ep["alive"][-1].any()
    # once done, a learner is never alive again
    for i in range(3):
        t_end = int(np.flatnonzero(ep["done"][:, i])[0])
        assert not ep["alive"][t_end + 1:, i].any()


# --- smoke runs ----------------------------------------------------------------------------------------------
SMOKE = {
    qmixwd: dict(episodes=4, demo_episodes=3, expert_fraction=0.34, batch_episodes=4, pretrain_updates_per_episode=2,
                 target_update_interval=3, progress=False),
    vn_maddpg: dict(episodes=4, batch_size=16, learning_starts=16, progress=False),
}


@pytest.mark.slow
@pytest.mark.parametrize("module", [qmixwd, vn_maddpg], ids=["qmixwd", "vn-maddpg"])
def test_smoke_run_writes_a_run_folder_that_evaluate_reads(module, tmp_path, recount):
    """A 4-episode run writes the files train.py writes, reproducibly; its greedy policy, loaded
    from the folder alone, is evaluated exactly as the rewards of its episodes recount (SR,
    collisions, time-outs, R, ATT), with 3 learners and zero-shot with 5 (§5.3)."""
    runs = []
    for name in ("a", "b"):
        cfg = module.Config(**SMOKE[module], seed=3, out=str(tmp_path / name))
        summary = module.train(cfg)
        runs.append(tmp_path / name)
    assert summary["train_episodes"] == 4 and summary["phase1_episodes"] == 0
    assert {"train_collisions", "wall_seconds"} <= summary.keys()
    config = json.loads((runs[0] / "config.json").read_text())
    assert config["algo"] == ("qmixwd" if module is qmixwd else "vn-maddpg") and config["learners"] == 3
    with open(runs[0] / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == EPISODES_CSV and len(rows) == 4
    assert {r["phase"] for r in rows} == {"phase2"} and {r["cycle"] for r in rows} == {"0"}
    # same seed, same numbers
    assert (runs[0] / "episodes.csv").read_text() == (runs[1] / "episodes.csv").read_text()
    a, b = (torch.load(r / "checkpoint.pt", weights_only=True) for r in runs)
    key = "agent" if module is qmixwd else "actor"
    assert all(torch.equal(a[key][k], b[key][k]) for k in a[key])
    # the deterministic policy, evaluated as MAPS is, with 3 learners and zero-shot with 5: the
    # metrics are those recounted from the rewards, and every action is the argmax of the
    # network stored in the checkpoint
    cfg, policy = module.load_policy(str(runs[0]))
    assert cfg["algo"] == config["algo"]
    seen = []

    def recording(obs, env):
        actions = policy(obs, env)
        seen.append((obs["workers"].copy(), actions))
        return actions

    for k, episodes in [(3, 2), (5, 1)]:
        m = evaluate.evaluate(E.IntersectionEnv(S.configurations(), k), recording, episodes, 0)
        assert json.dumps(m) == json.dumps(recount(E.IntersectionEnv(S.configurations(), k), policy, episodes, 0))
    assert {len(obs) for obs, _ in seen} == {3, 5}
    network = (qmixwd.agent_network if module is qmixwd else vn_maddpg.actor_network)(config["hidden"])
    network.load_state_dict(a[key])
    with torch.no_grad():
        for obs, actions in seen:
            assert np.array_equal(actions, network(torch.as_tensor(obs)).argmax(-1).numpy())


def test_greedy_policy_takes_each_learners_argmax_over_its_own_kinematics():
    """Both baselines act greedily at evaluation (common.greedy_policy): learner i's action is
    argmax_u of the shared network on its own row. Here logits = (vx, vy), so a learner picks
    ACCELERATE (index 1) exactly when its vy exceeds its vx, whatever the other rows hold."""
    network = torch.nn.Linear(4, 2, bias=False)
    with torch.no_grad():
        network.weight.copy_(torch.tensor([[0.0, 0, 1, 0], [0.0, 0, 0, 1]]))
    policy = greedy_policy(network)
    workers = np.array([[0.1, 0.2, 1.0, 0.0], [0.3, 0.4, 0.0, 1.0], [0.0, 0.0, -1.0, -0.5],
                        [0.0, 0.0, 0.5, 0.4], [9.0, 9.0, 0.0, 0.1]], np.float32)
    for k in (1, 3, 5):
        actions = policy({"workers": workers[:k]}, None)
        assert actions.tolist() == [0, 1, 1, 0, 1][:k]
    assert E.ACCELERATE == 1 and E.DECELERATE == 0


@pytest.mark.slow
def test_qmixwd_demonstration_stage_is_logged_apart_from_the_budget(tmp_path):
    cfg = qmixwd.Config(**SMOKE[qmixwd], out=str(tmp_path))
    summary = qmixwd.train(cfg)
    assert summary["pretrain_episodes"] == 3 and summary["train_episodes"] == 4
    with open(tmp_path / "pretrain.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and rows[0]["phase"] == "pretrain"
    # the first is the expert's (rule policy) episode: its outcome on the configuration it drew
    scenario = {c.name: c for c in S.configurations()}[rows[0]["scenario"]]
    expert = run_episode(E.IntersectionEnv([scenario], 3), rule_policy, scenario)
    assert (rows[0]["success"], rows[0]["steps"]) == (str(int(expert["success"])), str(expert["steps"]))


@pytest.mark.slow
@pytest.mark.parametrize("module,flag,line", [
    ("baselines.qmixwd", "--expert-fraction 2", "error: --expert-fraction must be in [0, 1], got 2.0"),
    ("baselines.vn_maddpg", "--episodes 0", "error: --episodes must be >= 1, got 0")])
def test_bad_input_gives_one_error_line(module, flag, line):
    """As train.py: the whole of stderr is one `error:` line, exit status 2, no traceback
    (tests/test_cli.py has every entry point's bad input)."""
    result = subprocess.run([sys.executable, "-m", module, *flag.split()], cwd=REPO, capture_output=True, text=True)
    assert (result.returncode, result.stderr, result.stdout) == (2, line + "\n", "")


# --- train.py's contract: checkpoints, Ctrl-C, --resume, --force, a non-finite loss ----------------------
RESUMABLE = {   # 15 and 12 episodes, a checkpoint every 4, one line of updates.jsonl each (every 10 episodes)
    qmixwd: dict(SMOKE[qmixwd], episodes=12, checkpoint_every=4),
    vn_maddpg: dict(SMOKE[vn_maddpg], episodes=12, checkpoint_every=4, hidden=16),
}




@pytest.mark.slow
@pytest.mark.parametrize("module", [qmixwd, vn_maddpg], ids=["qmixwd", "vn-maddpg"])
def test_ctrl_c_keeps_a_checkpoint_and_resume_equals_the_uninterrupted_run(module, tmp_path, monkeypatch, capsys):
    """Ctrl-C in the 10th episode (the last checkpoint is after the 8th) ends the
    run with one line naming --resume and exit status 130, checkpoint.pt loads with weights_only;
    `--resume DIR` replays from it and gives the uninterrupted run's logs byte for byte and its
    networks, optimizers, targets, replay and RNG streams bit for bit."""
    a, b = tmp_path / "a", tmp_path / "b"
    module.train(module.Config(**RESUMABLE[module], out=str(a)))
    played, play = [], module.play_episode

    def interrupting(*args):
        if len(played) == 9:
            raise KeyboardInterrupt
        played.append(1)
        return play(*args)
    monkeypatch.setattr(module, "play_episode", interrupting)
    with pytest.raises(SystemExit) as exit_:
        module.main(["--out", str(b), *[f"--{k.replace('_', '-')}={v}" for k, v in RESUMABLE[module].items()
                                         if k != "progress"], "--no-progress"])
    monkeypatch.undo()
    assert exit_.value.code == 130
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"interrupted: {b}/checkpoint.pt holds the last checkpoint; continue with --resume {b}")
    assert torch.load(b / "checkpoint.pt", weights_only=True)["run"]["episodes"] == 8
    assert not (b / "summary.json").exists()

    assert module.main(["--resume", str(b)]) == 0
    for name in ("episodes.csv", "updates.jsonl", "pretrain.csv"):
        assert (a / name).exists() == (b / name).exists() and (not (a / name).exists() or
                                                             (a / name).read_bytes() == (b / name).read_bytes()), name
    assert len((a / "updates.jsonl").read_text().splitlines()) >= 1
    state_a, state_b = (torch.load(r / "checkpoint.pt", weights_only=True) for r in (a, b))
    for state in (state_a, state_b):
        state["run"].pop("wall_seconds")
    state_b["config"]["out"] = str(a)
    assert_same(state_a, state_b)


@pytest.mark.slow
@pytest.mark.parametrize("module", [qmixwd, vn_maddpg], ids=["qmixwd", "vn-maddpg"])
def test_force_overwrites_a_finished_run_and_an_overwrite_cut_short_is_unfinished(module, tmp_path, monkeypatch,
                                                                                  capsys):
    """Without --force a finished run is refused (tests/test_cli.py); with it,
    summary.json (and the old evaluation.json) go before anything is written, so an overwrite that
    is interrupted leaves a folder that no report takes for finished."""
    out = tmp_path / "run"
    cfg = dict(SMOKE[module], out=str(out))
    module.train(module.Config(**cfg))
    (out / "evaluation.json").write_text("{}")
    monkeypatch.setattr(module, "play_episode", lambda *args: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(SystemExit) as exit_:
        module.train(module.Config(**cfg, force=True))
    assert exit_.value.code == 130
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt", "config.json", "episodes.csv", "updates.jsonl"]
    assert (out / "episodes.csv").read_text().splitlines() == [",".join(EPISODES_CSV)]
    monkeypatch.undo()
    assert module.train(module.Config(**cfg, force=True))["train_episodes"] == 4


@pytest.mark.slow
@pytest.mark.parametrize("module", [qmixwd, vn_maddpg], ids=["qmixwd", "vn-maddpg"])
def test_a_loss_that_is_not_finite_stops_the_run_with_one_line(module, tmp_path, capsys):
    """Rewards scaled by 1e35 (a finite, in-range setting) make the TD loss
    overflow. The run stops at that update, before the weights take it in: one error line, exit
    status 2, the checkpoint before it kept, no summary.json."""
    out = tmp_path / "run"
    argv = [f"--{k.replace('_', '-')}={v}" for k, v in SMOKE[module].items() if k != "progress"]
    with pytest.raises(SystemExit) as exit_:
        module.main([*argv, "--no-progress", "--reward-scale", "1e35", "--out", str(out)])
    captured = capsys.readouterr()
    assert exit_.value.code == 2 and captured.err.count("\n") == 1, captured.err
    assert captured.err.startswith("error: the ") and "loss is " in captured.err
    assert captured.err.endswith(f"(update 1): the run stopped; {out}/checkpoint.pt holds its last checkpoint\n")
    assert not (out / "summary.json").exists()
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert all(torch.isfinite(v).all() for v in state["agent" if module is qmixwd else "actor"].values())
