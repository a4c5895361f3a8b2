"""Tests for the command line (train.py's Parser, option, validate) and for bad input at every
entry point: one `error:` line, exit status 2, no traceback, and nothing written.

The matrix runs each entry point as a script does (`runpy`, run_name "__main__", so the
`if __name__ == "__main__"` line and sys.exit are part of it), every case in one subprocess so
that the suite pays Python's and torch's import time once: a traceback there is printed as it
would be in a shell, and a SystemExit whose code is not 2 (an uncaught message exits 1) is seen
as such. Every case starts in an empty working directory, and the whole workspace (run folders,
checkpoints, files) must be byte for byte the same afterwards.
"""
import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

import train
from baselines import qmixwd

REPO = Path(__file__).resolve().parent.parent


# --- the command line: ranges, the validator, the parser ------------------------------------------------------
@dataclass
class Toy:
    rate: float = train.option(0.5, "a rate (ours)", "(0, 1]")
    count: int = train.option(2, "a count", "[1, inf)")
    mode: str = train.option("a", "a mode", choices=("a", "b"))
    name: str = train.option("", "a name")
    on: bool = train.option(True, "a switch")

    def __post_init__(self):
        train.validate(self, [(self.count < 10 or self.rate < 1, "--count >= 10 needs --rate < 1")])


def parser_for(defaults=None):
    parser = train.Parser(prog="toy")
    train.add_config_flags(parser, Toy, defaults)
    return parser


def test_config_flags_hold_only_what_was_given():
    """A flag not given is absent, so a preset underneath is not overwritten by a default."""
    parser = parser_for()
    assert vars(parser.parse_args([])) == {}
    assert vars(parser.parse_args(["--no-on", "--rate", "2"])) == {"on": False, "rate": 2.0}


def test_config_flags_help_shows_the_given_defaults_else_the_fields():
    text = " ".join(parser_for({"rate": 0.25}).format_help().split())
    assert "--rate RATE a rate (ours) (default: 0.25)" in text
    assert "--on, --no-on a switch (default: True)" in text
    assert "--name NAME a name" in text and "default: None" not in text and "(default: )" not in text


@pytest.mark.parametrize("values, message", [
    (dict(rate=float("nan")), "--rate must be a finite number, got nan"),
    (dict(rate=float("inf")), "--rate must be a finite number, got inf"),
    (dict(rate=0.0), "--rate must be in (0, 1], got 0.0"),
    (dict(rate=1.5), "--rate must be in (0, 1], got 1.5"),
    (dict(count=0), "--count must be >= 1, got 0"),
    (dict(count=2.0), "--count must be an integer, got 2.0"),
    (dict(count=True), "--count must be an integer, got True"),        # a bool is no number
    (dict(rate="0.5"), "--rate must be a number, got '0.5'"),
    (dict(mode="c"), "--mode must be one of a, b, got 'c'"),
    (dict(count=10, rate=1.0), "--count >= 10 needs --rate < 1"),
])
def test_validate_checks_type_finiteness_range_and_the_checks_between_fields(values, message):
    with pytest.raises(train.ConfigError) as error:
        Toy(**values)
    assert str(error.value) == message


def test_a_range_includes_exactly_its_closed_bounds():
    Toy(rate=1.0, count=1)              # both closed bounds are allowed
    Toy(rate=1, count=9) and Toy(rate=0.5, count=10 ** 9)   # an int is a float too; [1, inf) has no top
    assert train.problem(0.0, float, "(0, 1]") and not train.problem(1e-300, float, "(0, 1]")
    assert train.problem(2 ** 32, int, train.SEEDS) and not train.problem(2 ** 32 - 1, int, train.SEEDS)


def test_parser_takes_whole_flag_names_only_and_fails_in_one_line():
    """allow_abbrev=False: `--rat 2` is not `--rate 2`; the error is an
    InputError (a SystemExit), `error: ...` with no usage block."""
    with pytest.raises(train.InputError) as error:
        parser_for().parse_args(["--rat", "0.2"])
    assert error.value.code == "error: unrecognized arguments: --rat 0.2"
    with pytest.raises(train.InputError, match="argument --count: invalid int value: 'x'"):
        parser_for().parse_args(["--count", "x"])
    with pytest.raises(train.InputError, match=r"argument --mode: invalid choice: 'c' \(choose from 'a', 'b'\)"):
        parser_for().parse_args(["--mode", "c"])
    with pytest.raises(train.InputError, match="argument --name: must not be empty"):
        parser_for().parse_args(["--name", ""])


def test_number_applies_the_same_check_to_a_plain_flag():
    parser = train.Parser()
    parser.add_argument("--seed", type=train.number(int, train.SEEDS))
    assert parser.parse_args(["--seed", "4294967295"]).seed == 2 ** 32 - 1
    with pytest.raises(train.InputError, match=r"argument --seed: must be in \[0, 4294967295\], got -1"):
        parser.parse_args(["--seed", "-1"])


def test_entry_point_makes_an_input_error_one_line_and_exit_2(capsys):
    @train.entry_point
    def main(argv=None):
        train.fail("what went wrong, and where")

    with pytest.raises(SystemExit) as exit_:
        main([])
    assert exit_.value.code == 2 and capsys.readouterr().err == "error: what went wrong, and where\n"


def test_an_input_error_crosses_a_process_pool_unchanged():
    """A sweep's run that fails in a worker process arrives in the driver as the same one line."""
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(1) as pool, pytest.raises(train.InputError) as error:
        pool.submit(train.fail, "a run failed").result()
    assert error.value.code == "error: a run failed"


# --- every entry point, bad input --------------------------------------------------------------------
SCRIPTS = {"train": "train.py", "evaluate": "evaluate.py", "scenarios": "scenarios.py", "ppo": "ppo.py",
           "research": "research.train", "experiments": "research.experiments", "analyses": "research.analyses",
           "qmixwd": "baselines.qmixwd", "vn_maddpg": "baselines.vn_maddpg", "generator": "tools.generator"}
# (id, entry point, argv, what the error line says); {W} is the workspace, each case's working
# directory an empty folder inside it
CASES = [
    # row 1: a folder that holds a run is refused unless --force (or --resume)
    ("1-train-out-finished", "train", ["--preset", "smoke", "--out", "{W}/finished"],
     "--out {W}/finished already holds a finished run (--force overwrites it)"),
    ("1-train-out-unfinished", "train", ["--preset", "smoke", "--out", "{W}/unfinished"],
     "--out {W}/unfinished already holds an unfinished run (--force overwrites it, --resume {W}/unfinished continues it)"),
    ("1-train-out-not-empty", "train", ["--preset", "smoke", "--out", "{W}/notes"], "--out {W}/notes already holds files"),
    ("1-qmixwd-out-finished", "qmixwd", ["--out", "{W}/finished"], "--out {W}/finished already holds a finished run"),
    ("1-vn-maddpg-out-finished", "vn_maddpg", ["--out", "{W}/finished"], "--out {W}/finished already holds a finished run"),
    # row 4: nothing to report is an error, not a report of "n/a"
    ("4-investigate-no-runs", "experiments", ["investigate", "--no-train", "--root", "{W}/empty"],
     "no finished runs of recipe, no-master, recipe-std1, recipe-32, recipe-no-norm, recipe-paper-ppo, recipe-ent0, "
     "recipe-alg1 under {W}/empty (run without --no-train)"),
    ("4-default-no-runs", "experiments", ["default", "--no-train", "--root", "{W}/empty"],
     "no finished runs of default, default-no-master, default-on-policy, default-bs2048, default-10k, recipe under "
     "{W}/empty (run without --no-train)"),
    # rows 5-7: every float flag finite and in its range
    ("5-learning-rate-inf", "train", ["--learning-rate", "inf"], "--learning-rate must be a finite number, got inf"),
    ("5-learning-rate-1e30", "train", ["--learning-rate", "1e30"], "--learning-rate must be in (0, 1], got 1e+30"),
    ("5-ent-coef-nan", "train", ["--ent-coef", "nan"], "--ent-coef must be a finite number, got nan"),
    ("5-vf-coef-nan", "train", ["--vf-coef", "nan"], "--vf-coef must be a finite number, got nan"),
    ("5-max-grad-norm-nan", "train", ["--max-grad-norm", "nan"], "--max-grad-norm must be a finite number, got nan"),
    ("5-master-ent-coef-nan", "research", ["--master-ent-coef", "nan"], "--master-ent-coef must be a finite number, got nan"),
    ("5-adam-eps-0", "train", ["--adam-eps", "0"], "--adam-eps must be in (0, 1], got 0.0"),
    ("5-log-std-init-nan", "train", ["--log-std-init", "nan"], "--log-std-init must be a finite number, got nan"),
    ("6-clip-range-nan", "train", ["--clip-range", "nan"], "--clip-range must be a finite number, got nan"),
    ("6-clip-range-negative", "train", ["--clip-range", "-1"], "--clip-range must be in (0, 1], got -1.0"),
    ("6-max-grad-norm-negative", "train", ["--max-grad-norm", "-1"], "--max-grad-norm must be > 0, got -1.0"),
    ("6-phase1-target-2", "train", ["--phase1-target", "2"], "--phase1-target must be in [0, 1], got 2.0"),
    ("7-qmixwd-learning-rate-inf", "qmixwd", ["--learning-rate", "inf", "--episodes", "3", "--demo-episodes", "2"],
     "--learning-rate must be a finite number, got inf"),
    ("7-vn-maddpg-tau-nan", "vn_maddpg", ["--tau", "nan"], "--tau must be a finite number, got nan"),
    ("7-vn-maddpg-batch-above-buffer", "vn_maddpg", ["--batch-size", "64", "--buffer-size", "8"],
     "--buffer-size must be >= --batch-size"),
    # row 8: seeds NumPy takes, before any work
    ("8-train-seed-negative", "train", ["--seed", "-1"], "--seed must be in [0, 4294967295], got -1"),
    ("8-train-seed-2-32", "train", ["--seed", "4294967296"], "--seed must be in [0, 4294967295], got 4294967296"),
    ("8-qmixwd-seed-negative", "qmixwd", ["--seed", "-1"], "--seed must be in [0, 4294967295], got -1"),
    ("8-vn-maddpg-seed-2-32", "vn_maddpg", ["--seed", "4294967296"], "--seed must be in [0, 4294967295], got 4294967296"),
    ("8-evaluate-seed-negative", "evaluate", ["--seed", "-1"], "argument --seed: must be in [0, 4294967295], got -1"),
    ("8-generator-seed-negative", "generator", ["--bases", "1", "--seed", "-1"],
     "argument --seed: must be in [0, 4294967295], got -1"),
    ("8-table2-seeds-negative", "experiments", ["table2", "--seeds", "-1"],
     "argument --seeds: must be in [0, 4294967295], got -1"),
    ("8-analyses-seeds-negative", "analyses", ["--seeds", "-1"], "argument --seeds: must be in [0, 4294967295], got -1"),
    # row 9: a checkpoint that cannot be resumed
    ("9-resume-networks-only", "train", ["--resume", "{W}/networks-only"],
     "{W}/networks-only/checkpoint.pt cannot be resumed: it holds no 'progress'"),
    ("9-resume-a-baseline", "train", ["--resume", "{W}/qmixwd"],
     "--resume: {W}/qmixwd/checkpoint.pt is not a MAPS checkpoint (its config says qmixwd)"),
    ("9-baseline-resume-maps", "qmixwd", ["--resume", "{W}/finished"],
     "--resume: {W}/finished/checkpoint.pt is not a qmixwd checkpoint (its config says maps)"),
    ("9-resume-does-not-fit", "train", ["--resume", "{W}/proto-dim-2"],
     "{W}/proto-dim-2/checkpoint.pt cannot be resumed: size mismatch for log_std"),
    ("9-resume-with-a-flag", "train", ["--resume", "{W}/unfinished", "--cycles", "5"],
     "--resume continues a run with its own config; drop --cycles"),
    # row 11: a baseline's checkpoint whose config disagrees with its weights, or lacks a setting
    ("11-qmixwd-config-disagrees", "evaluate", ["{W}/qmixwd-hidden-32"],
     "{W}/qmixwd-hidden-32/checkpoint.pt is not a usable qmixwd checkpoint: size mismatch for 0.weight"),
    ("11-qmixwd-config-lacks-hidden", "evaluate", ["{W}/qmixwd-no-hidden"],
     "{W}/qmixwd-no-hidden/checkpoint.pt is not a usable qmixwd checkpoint: its config has no 'hidden'"),
    # row 12: paths checked first
    ("12-train-out-is-a-file", "train", ["--preset", "smoke", "--out", "{W}/notes/a.txt"],
     "--out {W}/notes/a.txt: {W}/notes/a.txt is a file, not a folder"),
    ("12-train-out-under-a-file", "train", ["--preset", "smoke", "--out", "{W}/notes/a.txt/run"],
     "--out {W}/notes/a.txt/run: {W}/notes/a.txt is a file, not a folder"),
    ("12-qmixwd-out-is-a-file", "qmixwd", ["--out", "{W}/notes/a.txt"],
     "--out {W}/notes/a.txt: {W}/notes/a.txt is a file, not a folder"),
    ("12-gif-missing-folder", "evaluate", ["--gif", "{W}/nowhere/episode.gif"],
     "--gif {W}/nowhere/episode.gif: no folder {W}/nowhere"),
    ("12-gif-not-a-gif", "evaluate", ["--gif", "{W}/episode.txt"], "--gif {W}/episode.txt: the file name must end in .gif"),
    ("12-analyses-results-is-a-file", "analyses", ["--results", "{W}/notes/a.txt", "--no-train"],
     "--results {W}/notes/a.txt: {W}/notes/a.txt is a file, not a folder"),
    # rows 13-14: scenario files
    ("13-scenarios-not-utf-8", "evaluate", ["--rule", "--scenarios", "{W}/latin1.json"],
     "{W}/latin1.json: cannot read scenarios: not UTF-8 text"),
    ("13-scenarios-py-not-utf-8", "scenarios", ["--scenarios", "{W}/latin1.json"],
     "{W}/latin1.json: cannot read scenarios: not UTF-8 text"),
    ("14-scenarios-no-learner", "evaluate", ["--rule", "--scenarios", "{W}/no-learner.json"],
     "{W}/no-learner.json: scenario 'all-background' marks no vehicle as a learner"),
    # row 15: a run folder whose logs are shorter than its checkpoint
    ("15-resume-episodes-csv-deleted", "train", ["--resume", "{W}/no-episodes"],
     "cannot resume: {W}/no-episodes/episodes.csv: No such file or directory"),
    ("15-resume-episodes-csv-cut", "train", ["--resume", "{W}/cut"],
     "cannot resume: {W}/cut/episodes.csv holds 2 episodes, fewer than the 8 its checkpoint has seen"),
    # row 16: checkpoints that are not what they claim
    ("16-config-lacks-learners", "evaluate", ["{W}/no-learners"],
     "{W}/no-learners/checkpoint.pt is not a usable MAPS checkpoint: its config has no 'learners'"),
    ("16-algo-is-a-list", "evaluate", ["{W}/algo-list"], "{W}/algo-list: unknown algo ['qmixwd'] in config.json"),
    ("16-a-bare-tensor", "evaluate", ["{W}/bare-tensor"],
     "{W}/bare-tensor/checkpoint.pt is not a usable MAPS checkpoint: it holds no config"),
    # row 17: tools.generator --bases N and --generate N need N >= 1
    ("17-bases-negative", "generator", ["--bases", "-1"], "argument --bases: must be >= 1, got -1"),
    ("17-bases-0", "generator", ["--bases", "0"], "argument --bases: must be >= 1, got 0"),
    ("17-generate-0", "generator", ["--generate", "0"], "argument --generate: must be >= 1, got 0"),
    # row 19: no prefix matching
    ("19-train-proto", "train", ["--proto", "8"], "unrecognized arguments: --proto 8"),
    ("19-evaluate-epi", "evaluate", ["--rule", "--epi", "1"], "unrecognized arguments: --epi"),   # 1 is RUN_DIR
    ("19-qmixwd-demo", "qmixwd", ["--demo", "1"], "unrecognized arguments: --demo 1"),
    ("19-experiments-see", "experiments", ["table2", "--see", "1"], "unrecognized arguments: --see 1"),
    # row 20: one style for everything else
    ("20-out-empty", "train", ["--out", ""], "argument --out: must not be empty"),
    ("20-qmixwd-out-empty", "qmixwd", ["--out", ""], "argument --out: must not be empty"),
    ("20-config-names-no-flag", "evaluate", ["{W}/learners-7"],
     "{W}/learners-7/checkpoint.pt is not a usable MAPS checkpoint: its config's learners must be in [1, 5], got 7"),
    ("20-ppo-n-steps-0", "ppo", ["--n-steps", "0"], "argument --n-steps: must be >= 1, got 0"),
    ("20-ppo-lr-nan", "ppo", ["--lr", "nan"], "argument --lr: must be a finite number, got nan"),
    ("20-missing-run-folder", "evaluate", ["{W}/nope"], "no checkpoint at {W}/nope/checkpoint.pt"),
    ("20-no-weights-only-advice", "evaluate", ["{W}/pickle"],
     "{W}/pickle/checkpoint.pt is not a usable MAPS checkpoint: UnpicklingError"),
    ("20-unknown-algo", "evaluate", ["{W}/unknown-algo"], "{W}/unknown-algo: unknown algo 'dqn' in config.json"),
    ("20-init-from-does-not-fit", "research", ["--preset", "smoke", "--init-from", "{W}/finished", "--proto-dim", "2"],
     "--init-from {W}/finished: its networks do not fit this config"),
    ("20-jobs-0", "experiments", ["table2", "--jobs", "0"], "argument --jobs: must be >= 1, got 0"),
    ("20-analyses-episodes-9", "analyses", ["--episodes", "9"], "argument --episodes: must be >= 10, got 9"),
]

# found once train.py has set the run up and said so on stdout (one line: "training DIR ..." or
# "resuming DIR ..."); still before any episode is played or any file is written
ANNOUNCED = {"9-resume-networks-only", "9-resume-does-not-fit", "15-resume-episodes-csv-deleted",
             "15-resume-episodes-csv-cut", "20-init-from-does-not-fit"}

DRIVER = r"""
import contextlib, io, json, os, runpy, signal, sys, traceback, warnings
sys.path.insert(0, sys.argv[1])
warnings.filterwarnings("ignore", message=".*found in sys.modules after import of package")  # runpy, run twice
scripts, cases, home = json.loads(sys.argv[2]), json.loads(sys.argv[3]), sys.argv[4]


def too_long(*_):
    raise TimeoutError("bad input must fail at once; this case ran for 60 s")
signal.signal(signal.SIGALRM, too_long)
results = []
for name, entry, argv in cases:
    signal.alarm(60)
    os.makedirs(os.path.join(home, name))
    os.chdir(os.path.join(home, name))                    # an empty working directory of its own
    script = scripts[entry]
    sys.argv = [script, *argv]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            if script.endswith(".py"):
                runpy.run_path(os.path.join(sys.path[0], script), run_name="__main__")
            else:
                runpy.run_module(script, run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as e:                          # what `python script` would exit with
            code = 0 if e.code is None else e.code if isinstance(e.code, int) else f"SystemExit({e.code!r}) exits 1"
        except BaseException:
            traceback.print_exc()
            code = "traceback"
    results.append({"code": code, "stdout": out.getvalue(), "stderr": err.getvalue(),
                    "cwd": sorted(os.listdir("."))})
signal.alarm(0)
print(json.dumps(results))
"""


def snapshot(root):
    """Every file under root with its size and bytes' hash, and every folder."""
    import hashlib
    state = {}
    for folder, dirs, files in os.walk(root):
        state[folder] = "folder"
        for f in files:
            path = os.path.join(folder, f)
            state[path] = hashlib.sha1(Path(path).read_bytes()).hexdigest()
    return state


def edit_checkpoint(src, dst, edit):
    shutil.copytree(src, dst)
    state = torch.load(dst / "checkpoint.pt", weights_only=True)
    torch.save(edit(state), dst / "checkpoint.pt")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """The folders and files the cases point at: a finished smoke run and copies of it broken
    one way each, a run with no optimizer state (like pretrained/), QMIXwD checkpoints, scenario
    files."""
    W = tmp_path_factory.mktemp("workspace")
    finished = W / "finished"
    train.train(train.Config(**{**train.PRESETS["smoke"], "cycles": 1}, out=str(finished)))
    shutil.copytree(finished, W / "unfinished")
    (W / "unfinished" / "summary.json").unlink()
    shutil.copytree(REPO / "pretrained", W / "networks-only")

    def config(**changes):
        def edit(state):
            state["config"].update(changes)
            return state
        return edit

    def without(key):
        def edit(state):
            del state["config"][key]
            return state
        return edit
    edit_checkpoint(finished, W / "proto-dim-2", config(proto_dim=2))
    edit_checkpoint(finished, W / "learners-7", config(learners=7))
    edit_checkpoint(finished, W / "no-learners", without("learners"))
    edit_checkpoint(finished, W / "bare-tensor", lambda state: torch.zeros(3))
    edit_checkpoint(finished, W / "pickle", lambda state: {**state, "args": argparse.Namespace(a=1)})  # no weights
    shutil.copytree(finished, W / "no-episodes")
    (W / "no-episodes" / "episodes.csv").unlink()
    shutil.copytree(finished, W / "cut")
    lines = (W / "cut" / "episodes.csv").read_bytes().splitlines(keepends=True)
    (W / "cut" / "episodes.csv").write_bytes(b"".join(lines[:3]))
    for name, config_json in (("algo-list", {"algo": ["qmixwd"]}), ("unknown-algo", {"algo": "dqn"})):
        shutil.copytree(finished, W / name)
        (W / name / "config.json").write_text(json.dumps(config_json))
    # QMIXwD: a checkpoint as RunFolder writes it, without training
    cfg = qmixwd.Config(out=str(W / "qmixwd"))
    state = {"config": {"algo": "qmixwd", **dataclasses.asdict(cfg)}, **qmixwd.QMIXwD(cfg).state_dict()}
    for name, change in (("qmixwd", {}), ("qmixwd-hidden-32", {"hidden": 32})):
        (W / name).mkdir()
        (W / name / "config.json").write_text(json.dumps({**state["config"], **change}))
        train.save_checkpoint(W / name, {**state, "config": {**state["config"], **change}})
    (W / "qmixwd-no-hidden").mkdir()
    (W / "qmixwd-no-hidden" / "config.json").write_text(json.dumps({"algo": "qmixwd"}))
    train.save_checkpoint(W / "qmixwd-no-hidden", {**state, "config": {k: v for k, v in state["config"].items()
                                                                     if k != "hidden"}})
    (W / "notes").mkdir()
    (W / "notes" / "a.txt").write_text("a folder that is not a run\n")
    (W / "empty").mkdir()
    (W / "latin1.json").write_bytes('[{"name": "café"}]'.encode("latin-1"))
    background = [{"approach": a, "distance": 10, "turn": "straight", "learner": False} for a in "NESW"]
    (W / "no-learner.json").write_text(json.dumps([{"name": "all-background", "vehicles": background}]))
    return W


@pytest.fixture(scope="module")
def outcomes(workspace, tmp_path_factory):
    """Every case run once, in one subprocess (see the module docstring): {case id: result}."""
    home = tmp_path_factory.mktemp("cwd")
    before = snapshot(workspace)
    cases = [[name, entry, [a.replace("{W}", str(workspace)) for a in argv]] for name, entry, argv, _ in CASES]
    proc = subprocess.run([sys.executable, "-c", DRIVER, str(REPO), json.dumps(SCRIPTS), json.dumps(cases), str(home)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    results = dict(zip([c[0] for c in CASES], json.loads(proc.stdout.splitlines()[-1])))
    return results, before, snapshot(workspace)


@pytest.mark.slow
@pytest.mark.parametrize("name, entry, argv, message", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_error_line_exit_2_and_writes_nothing(name, entry, argv, message, outcomes, workspace):
    """For each row's bad input, the whole of stderr is one line starting `error:`
    (no usage block, no traceback, no advice to load untrusted pickles), the exit status is 2,
    stdout is empty, and nothing was written: no run folder in the working directory, and every
    file of the workspace as it was."""
    results, before, after = outcomes
    r = results[name]
    line = "error: " + message.replace("{W}", str(workspace))
    assert r["code"] == 2, r
    assert len(r["stdout"].splitlines()) == (name in ANNOUNCED), r
    assert "Traceback" not in r["stderr"] and "weights_only" not in r["stderr"], r
    lines = r["stderr"].splitlines()
    assert len(lines) == 1 and lines[0].startswith(line), r["stderr"]
    assert r["cwd"] == [], r["cwd"]
    assert after == before


# --- the same from a real shell, where the interpreter itself prints what is not caught --------------
@pytest.mark.slow
@pytest.mark.parametrize("argv, line", [
    (["train.py", "--learners", "9"], "error: --learners must be in [1, 5], got 9"),
    (["evaluate.py", "{W}/nope"], "error: no checkpoint at {W}/nope/checkpoint.pt"),
    (["-m", "baselines.qmixwd", "--resume", "{W}/networks-only"],
     "error: --resume: {W}/networks-only/checkpoint.pt is not a qmixwd checkpoint (its config says maps)"),
    (["-m", "research.experiments", "table2", "--seeds", "-1"],
     "error: argument --seeds: must be in [0, 4294967295], got -1"),
], ids=["train", "evaluate", "qmixwd", "experiments"])
def test_a_shell_sees_the_same_one_line_and_exit_2(argv, line, workspace, tmp_path):
    argv = [a.replace("{W}", str(workspace)) for a in argv]
    if argv[0].endswith(".py"):
        argv[0] = str(REPO / argv[0])                   # run from another folder, as a user may
    proc = subprocess.run([sys.executable, *argv], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert (proc.returncode, proc.stdout, proc.stderr) == (2, "", line.replace("{W}", str(workspace)) + "\n")
    assert list(tmp_path.iterdir()) == []


def read_only(folder):
    """Make `folder` read-only for this process: chmod, unless root ignores it; then None, and
    the caller needs a read-only mount."""
    folder.chmod(0o555)
    if not os.access(folder, os.W_OK):
        return []
    folder.chmod(0o755)
    if shutil.which("unshare") is None or subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode:
        pytest.skip("root ignores file modes and cannot make a private read-only mount here")
    return ["unshare", "-m", "sh", "-c", 'mount -t tmpfs -o ro tmpfs "$0" && exec "$@"', str(folder)]


@pytest.mark.slow
@pytest.mark.parametrize("entry", ["train.py", "baselines.qmixwd"])
def test_out_in_a_read_only_folder_is_one_error_line_before_any_work(entry, tmp_path):
    """`--out` inside a folder that cannot be written is refused at once."""
    folder = tmp_path / "ro"
    folder.mkdir()
    wrap = read_only(folder)
    command = [sys.executable, *(["train.py", "--preset", "smoke"] if entry == "train.py" else ["-m", entry]),
               "--out", str(folder / "run")]
    proc = subprocess.run(wrap + command, cwd=REPO, capture_output=True, text=True, timeout=120)
    folder.chmod(0o755)
    assert (proc.returncode, proc.stdout) == (2, ""), proc.stderr
    assert proc.stderr == f"error: --out {folder / 'run'}: {folder} is not writable\n"


@pytest.mark.slow
def test_a_full_disk_stops_a_run_with_one_line_and_keeps_the_last_checkpoint(tmp_path):
    """Not in the audit: the disk fills up during a run. The write that fails names its file and
    leaves no temporary file; the checkpoint before it is still there; there is no summary.json."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode:
        pytest.skip("a small private disk needs root and unshare")
    script = (f'mount -t tmpfs -o size=900k tmpfs "$0" && {sys.executable} train.py --preset smoke --cycles 3 '
              f'--episodes-per-cycle 30 --out "$0/run"; echo "exit $?"; ls "$0/run"')
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script, str(disk)], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.stderr == f"error: No space left on device: {disk / 'run' / 'checkpoint.pt'}\n", proc.stderr
    assert proc.stdout.splitlines()[1:] == ["exit 2", "checkpoint.pt", "config.json", "episodes.csv", "updates.jsonl"]
