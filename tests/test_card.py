"""The modules of the design card copy out: each runs in an empty folder with only the modules it
needs beside it (maps.py, ppo.py and env.py alone, scenarios.py with env.py, train.py and
evaluate.py with the six), so a student can take one into coursework. Without vector_env.py,
train.py plays the same episodes on highway-env (env.Lockstep)."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import train
from conftest import assert_same

REPO = Path(__file__).resolve().parent.parent
CARD = ("maps.py", "ppo.py", "env.py", "scenarios.py", "train.py", "evaluate.py")


def copied(folder, *names):
    """`folder` holding only copies of the repo's files `names`."""
    folder.mkdir()
    for name in names:
        shutil.copy(REPO / name, folder / name)
    return folder


def run(folder, *argv):
    """A command in `folder`, with nothing of the repo importable: its output, or the failure."""
    environment = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run([sys.executable, *argv], cwd=folder, capture_output=True, text=True, timeout=600,
                          env={**environment, "SDL_VIDEODRIVER": "offscreen"})
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_maps_ppo_env_run_alone_and_scenarios_with_env(tmp_path):
    """maps.py prints its networks; ppo.py computes GAE; env.py plays a hand-made configuration;
    scenarios.py lists the 72 as JSON; none finds another of the project's modules."""
    assert "Master: " in run(copied(tmp_path / "maps", "maps.py"), "maps.py")
    assert run(copied(tmp_path / "ppo", "ppo.py"), "-c", "import numpy as np, ppo; print(ppo.compute_gae("
               "np.array([1.0, 1.0]), np.array([0.0, 0.0]), 0.0, True, 1.0, 1.0)[0].tolist())") == "[2.0, 1.0]\n"
    script = ("import types, env; v = types.SimpleNamespace(approach='S', distance=10.0, turn='straight', learner=True); "
              "e = env.IntersectionEnv([types.SimpleNamespace(name='one', vehicles=(v,))], 1); e.reset(seed=0); "
              "print(e.step([1])[0]['workers'].shape)")
    assert run(copied(tmp_path / "env", "env.py"), "-c", script) == "(1, 4)\n"
    assert run(copied(tmp_path / "scenarios", "scenarios.py", "env.py"), "scenarios.py", "--json").count('"name"') == 72


@pytest.mark.slow
@pytest.mark.parametrize("vector", [True, False])
def test_train_and_evaluate_run_with_the_six_modules_the_vector_env_optional(vector, tmp_path):
    """`python train.py` and `python evaluate.py RUN` in a folder of the six card modules (and
    vector_env.py or not): a smoke run trains and evaluates; without the vector env its episodes
    are the same, played on highway-env."""
    folder = copied(tmp_path / "card", *CARD, *(("vector_env.py",) if vector else ()))
    run(folder, "train.py", "--preset", "smoke", "--out", "run", "--lockstep", "2")
    assert "MAPS (run, z trained)" in run(folder, "evaluate.py", "run", "--episodes", "2")
    reference = tmp_path / "reference"
    train.train(train.Config(**train.PRESETS["smoke"], lockstep=2, out=str(reference)))
    for log in ("episodes.csv", "updates.jsonl"):
        assert (folder / "run" / log).read_bytes() == (reference / log).read_bytes(), log
    ours, theirs = (train.load_checkpoint(str(d)) for d in (folder / "run", reference))
    for piece in ("master", "worker", "master_opt", "worker_opt"):
        assert_same(ours[piece], theirs[piece], piece)
