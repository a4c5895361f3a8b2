"""The plumbing around a training run, shared by train.py, evaluate.py, the baselines and the reports.

Nothing here is the paper's method; it is what every method writes and reads the same way, and a
student may skip it. In the order a run uses it:

    parse_run_args, run_command       a training command: its CLI over a Config, its first and last lines
    Run                               around a MAPS training run (train.Trainer): its run folder,
                                      counters, checkpoint and --resume, the progress bar
    check_out, start_run              before a run writes: a folder that holds a run is refused
                                      unless --force, and a run being written has no summary.json
    seed_everything                   Python's, NumPy's and torch's global RNGs
    atomic_write, RunLog, CSV_FIELDS  the run folder's files: episodes.csv (one row per training
                                      episode), updates.jsonl (one line per update), written so
                                      that Ctrl-C never leaves half a file
    save_checkpoint, load_checkpoint  checkpoint.pt, written atomically, loaded with weights_only:
                                      the one loader, whose errors are one line (CheckpointError),
    resumed_config                    ... the config --resume continues with,
    checkpoint_fits                   ... and the same line when its tensors do not fit
    stops_cleanly                     Ctrl-C or a non-finite loss in a run: one line, the checkpoint kept
    make_networks, load_run           a MAPS run's Master and Worker rebuilt from its checkpoint alone;
    copy_networks                     ... or copied into another run's (--init-from);
    make_env                          ... and the env its policy plays on (the run's --route-obs)
    summarize, plot_curves            summary.json and curves.png, after the run
    read_episodes, moving_average     for the reports that read run folders (research/)

The command line itself (flags from a Config, their ranges, one-line errors) is cli.py's.
"""
import contextlib
import csv
import dataclasses
import importlib
import io
import json
import os
import pickle
import random
import shlex
import sys
import time

import numpy as np
import torch
from tqdm import tqdm

import env as E
from cli import ConfigError, InputError, Parser, add_config_flags, check_folder, fail
from maps import Master, Worker


# --- before a run writes ---------------------------------------------------------------------------
# what a run writes into its folder; summary.json first, for a run that has none is unfinished
RUN_FILES = ("summary.json", "evaluation.json", "curves.png", "pretrain.csv", "checkpoint.pt", "config.json",
             "episodes.csv", "updates.jsonl")


def check_out(out, force=False):
    """InputError unless a new run can be written into `out`, checked before any work: a folder
    that is not empty (a finished run, an unfinished one, anything) is refused unless `force`;
    `out` must be, or be made in, a writable folder (cli.check_folder). Writes nothing."""
    if os.path.isdir(out) and os.listdir(out) and not force:
        finished, started = (os.path.isfile(os.path.join(out, f)) for f in ("summary.json", "checkpoint.pt"))
        held = "a finished run" if finished else "an unfinished run" if started else "files"
        resume = f", --resume {out} continues it" if started and not finished else ""
        fail(f"--out {out} already holds {held} (--force overwrites it{resume})")
    check_folder(out, "--out")


def start_run(out, resume=False):
    """Mark `out` unfinished before a run writes into it (after check_out): its summary.json goes,
    and for a new run every file an earlier run wrote there (summary.json first, so an overwrite
    that is interrupted is never taken for a finished run)."""
    os.makedirs(out, exist_ok=True)
    for name in RUN_FILES[:1] if resume else RUN_FILES:
        with contextlib.suppress(FileNotFoundError):
            os.remove(os.path.join(out, name))


def seed_everything(seed):
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


# --- the run folder's files ------------------------------------------------------------------------
CSV_FIELDS = ["episode", "phase", "cycle", "scenario", "success", "collision", "reward",
              "master_reward", "travel_time", "steps"]


def atomic_write(path, write, binary=False):
    """Write via a temporary file and os.replace, so `path` is never half written; a write that
    fails (a full disk: OSError) leaves `path` as it was and no temporary file behind."""
    tmp = f"{path}.tmp"
    try:
        with open(tmp, "wb" if binary else "w") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        if isinstance(e, OSError) and not e.filename:
            raise OSError(e.errno, e.strerror, path) from None      # say which file could not be written
        raise


class RunLog:
    """episodes.csv and updates.jsonl, appended and flushed line by line; on resume they are cut
    back to what the checkpoint had seen (`episodes` rows, `updates` lines; InputError if they
    hold fewer). n_episodes and n_updates count what they hold. `bar`, when set, is a tqdm bar
    that each episode advances, showing the success and collision rates of the last 20."""

    def __init__(self, out, episodes=None, updates=None):
        self.episodes_path, self.updates_path = f"{out}/episodes.csv", f"{out}/updates.jsonl"
        if episodes is None:
            atomic_write(self.episodes_path, lambda f: csv.writer(f).writerow(CSV_FIELDS))
            atomic_write(self.updates_path, lambda f: None)
        else:
            self.truncate(episodes, updates)
        self.n_episodes, self.n_updates = episodes or 0, updates or 0
        self.csv_file = open(self.episodes_path, "a", newline="")
        self.csv = csv.DictWriter(self.csv_file, CSV_FIELDS)
        self.jsonl = open(self.updates_path, "a")
        self.recent = []     # the last 20 episodes, for the progress bar
        self.bar = None

    def truncate(self, episodes, updates):
        logs = []
        for path, header, keep, what in ((self.episodes_path, 1, episodes, "episodes"),
                                         (self.updates_path, 0, updates, "updates")):
            try:
                with open(path, "rb") as f:    # bytes: keep the csv module's line endings
                    lines = f.readlines()
            except OSError as e:
                fail(f"cannot resume: {path}: {e.strerror}")
            if len(lines) < header + keep:
                fail(f"cannot resume: {path} holds {max(len(lines) - header, 0)} {what}, fewer than the {keep} "
                     "its checkpoint has seen (--force starts the run over)")
            logs.append((path, lines[:header + keep]))
        for path, lines in logs:
            atomic_write(path, lambda f: f.writelines(lines), binary=True)

    def episode(self, row):
        self.csv.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self.csv_file.flush()
        self.n_episodes += 1
        self.recent = (self.recent + [row])[-20:]
        if self.bar is not None:
            sr = np.mean([r["success"] for r in self.recent])
            cr = np.mean([r["collision"] for r in self.recent])
            self.bar.set_postfix_str(f"{row['phase']} cycle {max(row['cycle'], 0)} SR20 {sr:.2f} CR20 {cr:.2f}")
            self.bar.update()

    def update(self, row):
        self.jsonl.write(json.dumps(row) + "\n")
        self.jsonl.flush()
        self.n_updates += 1

    def close(self):
        self.csv_file.close()
        self.jsonl.close()


# --- checkpoints -----------------------------------------------------------------------------------
def save_checkpoint(out, state):
    """out/checkpoint.pt, written atomically. `state` holds only tensors, numbers, strings and
    containers of them (and a "config" dict), so it loads with weights_only."""
    data = io.BytesIO()           # serialized first, so a full disk is an OSError, not torch's RuntimeError
    torch.save(state, data)
    atomic_write(f"{out}/checkpoint.pt", lambda f: f.write(data.getbuffer()), binary=True)


class CheckpointError(InputError):
    """A run folder without a usable checkpoint: one line, `error: <reason>` (cli.InputError)."""


METHODS = {"maps": "train", "qmixwd": "baselines.qmixwd", "vn-maddpg": "baselines.vn_maddpg"}   # config's "algo":
# the module whose Config the run's config is; a MAPS config names no algo
RESEARCH = "research.train"     # the module whose Config holds a MAPS run's research settings (as METHODS)
BEFORE = {"lockstep": 1}                # settings an older config lacks: the value its run played with
# settings an older config has that runs no longer take: how many processes played a batch's
# episodes (the numbers never depended on it)
DROPPED = ("processes", "workers")


def load_checkpoint(run_dir, algo="maps", needs=()):
    """The checkpoint dict of a run folder written by `algo`, loaded with weights_only, whose
    config is a valid Config of that method (missing settings take their defaults, except the
    ones in `needs`). CheckpointError, one line naming the problem, for anything else."""
    path = os.path.join(run_dir, "checkpoint.pt")
    name = "MAPS" if algo == "maps" else algo
    unusable = lambda why: CheckpointError(f"{path} is not a usable {name} checkpoint: {why}")
    if not os.path.isfile(path):
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError) as e:   # never torch's advice on pickles
        raise unusable(type(e).__name__) from None
    if not isinstance(state, dict) or not isinstance(state.get("config"), dict):
        raise unusable("it holds no config")
    config = state["config"] = {k: v for k, v in state["config"].items() if k not in DROPPED}
    found = config.get("algo", "maps")
    if found != algo:
        raise CheckpointError(f"{path} is not a {name} checkpoint (its config says {found})")
    cls = config_class(config, algo)
    fields = {f.name for f in dataclasses.fields(cls)}
    config.update({k: v for k, v in BEFORE.items() if k in fields and k not in config})
    unknown = [k for k in config if k not in fields | {"algo"}]
    missing = [k for k in needs if k not in config]
    if unknown or missing:
        raise unusable(f"its config has an unknown setting {unknown[0]!r}" if unknown else f"its config has no {missing[0]!r}")
    try:
        cls(**{k: v for k, v in config.items() if k != "algo"})
    except ConfigError as e:
        raise unusable(f"its config's {e.field} {e.problem}" if e.field else e.problem) from None
    return state


def config_class(config, algo="maps"):
    """The Config dataclass that reads a run's `config` (a dict): its method's, or for a MAPS run
    with settings train.Config does not have, research.train's (its research switches)."""
    cls = importlib.import_module(METHODS[algo]).Config
    if algo == "maps" and set(config) - {f.name for f in dataclasses.fields(cls)}:
        cls = importlib.import_module(RESEARCH).Config
    return cls


def resumed_config(run_dir, cls, algo="maps", given=()):
    """The Config of the run in run_dir, for `--resume DIR`, with out = run_dir. `given`: the
    other flags on the command line; --resume takes none (InputError naming the first)."""
    if given:
        fail(f"--resume continues a run with its own config; drop --{next(iter(given)).replace('_', '-')}")
    try:
        config = load_checkpoint(run_dir, algo)["config"]
    except CheckpointError as e:
        fail(f"--resume: {e.reason}")
    extra = set(config) - {f.name for f in dataclasses.fields(cls)} - {"algo"}
    defaults = {f.name: f.default for f in dataclasses.fields(config_class(config, algo))}
    if any(config[k] != defaults.get(k) for k in extra):      # a research setting that is not off
        fail(f"--resume: {run_dir} was trained with research settings: continue it with "
             f"python -m {RESEARCH} --resume {run_dir}")
    return cls(**{**{k: v for k, v in config.items() if k not in extra | {"algo"}}, "out": run_dir})


@contextlib.contextmanager
def checkpoint_fits(run_dir, what="is not a usable MAPS checkpoint"):
    """Around loading a checkpoint's pieces into networks, optimizers, buffers: a piece that is
    missing or does not fit is a CheckpointError, `<path> <what>: <the telling line>`."""
    try:
        yield
    except (RuntimeError, KeyError, TypeError, ValueError, IndexError) as e:
        if isinstance(e, KeyError):
            reason = f"it holds no {e.args[0]!r}"
        else:
            lines = str(e).strip().splitlines() or [type(e).__name__]
            reason = next((l.strip() for l in lines if "size mismatch" in l), lines[0].strip())
        raise CheckpointError(f"{os.path.join(run_dir, 'checkpoint.pt')} {what}: {reason}") from None


@contextlib.contextmanager
def stops_cleanly(out, log):
    """Around a run's training loop: Ctrl-C closes the logs and ends the run with one line naming
    its checkpoint and exit status 130; a non-finite loss (FloatingPointError) with one error line
    (exit status 2). Either way summary.json is not written: the run is visibly unfinished."""
    try:
        yield
    except KeyboardInterrupt:
        log.close()
        print(f"\ninterrupted: {out}/checkpoint.pt holds the last checkpoint; continue with --resume {out}",
              file=sys.stderr)
        raise SystemExit(130) from None
    except FloatingPointError as e:
        log.close()
        fail(f"{e}: the run stopped; {out}/checkpoint.pt holds its last checkpoint")


RESEARCH_NETWORKS = ("squash", "central_value", "worker_sees_all", "differentiable_proto", "route_obs")   # research/networks.py's


def make_networks(cfg):
    """Master and Worker as a run's config (a dict, config.json's content) describes them: the
    paper's (maps.py), or a research variant's (research/networks.py) where the config asks for one."""
    if any(cfg.get(k, False) for k in RESEARCH_NETWORKS):
        return importlib.import_module("research.networks").make_networks(cfg)
    master = Master(n_max=E.N_MAX, proto_dim=cfg["proto_dim"], log_std_init=cfg.get("log_std_init", 0.0),
                    obs_norm=cfg.get("obs_norm", False))
    return master, Worker(proto_dim=cfg["proto_dim"], obs_norm=cfg.get("obs_norm", False))


def make_env(cfg, scenarios, learners=None):
    """The env a run's policy plays on, as its config (a dict) observes it (--route-obs):
    `learners` learners, or the run's."""
    return E.IntersectionEnv(scenarios, learners or cfg["learners"], route_obs=cfg.get("route_obs", False))


def load_run(run_dir):
    """(config dict, Master, Worker) of a MAPS run folder, rebuilt from its checkpoint alone
    (STYLE §5), in eval mode. CheckpointError if the networks do not fit the config."""
    state = load_checkpoint(run_dir, needs=("learners", "proto_dim"))
    with checkpoint_fits(run_dir):
        master, worker = make_networks(state["config"])
        master.load_state_dict(state["master"])
        worker.load_state_dict(state["worker"])
    return state["config"], master.eval(), worker.eval()


def copy_networks(run_dir, master, worker):
    """Load a MAPS run folder's networks into `master` and `worker` (train.py --init-from); one
    error line if they do not fit."""
    _, source_master, source_worker = load_run(run_dir)
    try:
        master.load_state_dict(source_master.state_dict())
        worker.load_state_dict(source_worker.state_dict())
    except RuntimeError:
        fail(f"--init-from {run_dir}: its networks do not fit this config (proto-dim, obs-norm, squash, central-value and route-obs must match)")


# --- a MAPS training command ---------------------------------------------------------------------
def parse_run_args(argv, config, presets, default_preset, description, prog=None):
    """A training command's CLI over the Config dataclass `config`: one --kebab-case flag per field
    (under its GROUPS), on top of --preset (one of `presets`); plus --resume and --json. Returns
    (config, resume?, json?). Bad input or a --resume folder without a usable checkpoint is an
    InputError: one line. Whether --out may be written is the run's check (run_command, Run), not
    the parser's: parsing reads nothing but the command line and --resume's checkpoint."""
    first = Parser(add_help=False)      # the preset first, so --help shows its values
    first.add_argument("--preset", default=default_preset)
    preset = presets.get(first.parse_known_args(argv)[0].preset, {})
    parser = Parser(description=description, prog=prog)
    parser.add_argument("--preset", choices=sorted(presets), default=default_preset,
                        help="starting values: the recipe that learns, the paper's configuration (paper), "
                             "the prototype's recipe, or a tiny smoke run (on the paper's values) "
                             f"(default: {default_preset})")
    parser.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    parser.add_argument("--json", action="store_true",
                        help="print the config and the summary as two JSON lines instead of the human summary")
    add_config_flags(parser, config, preset, config.GROUPS)
    given = vars(parser.parse_args(argv))
    preset_name, resume, as_json = given.pop("preset"), given.pop("resume"), given.pop("json")
    if resume:
        return resumed_config(resume, config, given=given), True, as_json
    try:
        cfg = config(**{**presets[preset_name], **given})
    except ConfigError as e:
        parser.error(str(e))
    return cfg, False, as_json


def report(cfg, summary):
    """The lines a run ends with: what was trained, how well, where it is and what to run next."""
    episodes = summary["phase1_episodes"] + summary["train_episodes"]
    phases = f" (Phase 1: {summary['phase1_episodes']})" if summary["phase1_episodes"] else ""
    last = min(500, summary["train_episodes"] or summary["phase1_episodes"])
    rate = success_rate(read_episodes(f"{cfg.out}/episodes.csv"), 500)
    return (f"trained {episodes} episodes{phases} in {summary['wall_seconds']:.0f} s\n"
            f"training success rate over the last {last} episodes: {rate:.1%}\n"
            f"run folder: {cfg.out}\n"
            f"next: python evaluate.py {shlex.quote(cfg.out)}")


def run_command(argv, parse, train, schedule_name):
    """A training command: parse, refuse an --out that holds a run before the first line (which
    names the schedule), train, report. A non-finite loss stops the run with one line; its
    checkpoint is kept."""
    cfg, resume, as_json = parse(argv)
    if not resume:
        check_out(cfg.out, cfg.force)
    print(json.dumps(dataclasses.asdict(cfg)) if as_json else
          f"{'resuming' if resume else 'training'} {cfg.out}: {schedule_name(cfg)} (every setting is in its "
          "config.json)", flush=True)
    try:
        summary = train(cfg, resume)
    except FloatingPointError as e:          # ppo_update's non-finite loss: stop, keep the checkpoint
        raise InputError(f"{e}: the run stopped; {cfg.out}/checkpoint.pt holds its last checkpoint") from None
    print(json.dumps(summary) if as_json else report(cfg, summary))
    return 0


# --- a MAPS training run -------------------------------------------------------------------------
class Run:
    """The plumbing around a MAPS training run (train.Trainer): its run folder, its counters
    (`progress`), checkpoint.pt and --resume, the progress bar and where the time goes.

    - new: writes config.json, empty logs and a first checkpoint; resume: loads checkpoint.pt into
      the trainer and cuts the logs back to it;
    - `playing()` around each batch's episodes: saves first when cfg.checkpoint_seconds have passed
      since the last save, and counts the time as playing; checkpoint.pt is also written after
      every stage (Phase 1, a cycle: `end_stage`);
    - `going(total)`: the progress bar around the training loop; Ctrl-C keeps the last checkpoint
      and ends with one line; at the end summary.json and curves.png (`summary`).
    """

    def __init__(self, cfg, trainer, resume=False):
        if not resume:
            check_out(cfg.out, cfg.force)
        self.cfg, self.trainer = cfg, trainer
        # stage: how many of Phase 1 (if any), the cycles (or the imitation) are done; stage_episodes:
        # how many episodes of the next are; successes: theirs, in Phase 1 (its criterion reads them)
        self.progress = {"stage": 0, "stage_episodes": 0, "successes": [], "episode": 0, "phase1_episodes": 0,
                         "phase1_converged": False, "updates": 0, "sim_seconds": 0.0, "learn_seconds": 0.0,
                         "wall_seconds": 0.0, "cpu_seconds": 0.0}
        self.started = self.saved = self.learning = time.perf_counter()
        self.cpu_started = time.process_time()     # this process's CPU (user + system), for cpu_seconds
        self.saved_episode, self.bar, self.summary = 0, None, None
        if resume:
            state = load_checkpoint(cfg.out)
            with checkpoint_fits(cfg.out, "cannot be resumed"):
                self.load_state_dict(state)
            self.log = RunLog(cfg.out, self.progress["episode"], self.progress["updates"])   # refuses cut logs
            start_run(cfg.out, resume=True)
        else:
            start_run(cfg.out)
            atomic_write(f"{cfg.out}/config.json", lambda f: json.dump(dataclasses.asdict(cfg), f, indent=1))
            self.log = RunLog(cfg.out)
            self.save()

    # --- the checkpoint
    def state_dict(self):
        """checkpoint.pt's content: the config, the trainer's state, the counters and the PPO
        generator. Python's, NumPy's and torch's global RNGs are seeded (torch's draws the initial
        weights) but never drawn in training."""
        return {"config": dataclasses.asdict(self.cfg), **self.trainer.state_dict(), "progress": dict(self.progress),
                "rng": {"ppo": self.trainer.generator.get_state()}}

    def load_state_dict(self, state):
        if "stage_episodes" not in state["progress"]:
            raise CheckpointError(f"{self.cfg.out}/checkpoint.pt was written before each episode had its own random "
                                  "streams: it cannot be resumed, train it again")
        self.trainer.load_state_dict(state)
        self.progress = dict(state["progress"])
        self.trainer.generator.set_state(state["rng"]["ppo"])
        self.started = time.perf_counter() - self.progress["wall_seconds"]
        self.cpu_started = time.process_time() - self.progress.get("cpu_seconds", 0.0)   # 0 for a checkpoint without cpu_seconds
        self.saved_episode = self.progress["episode"]

    def save(self):
        """Write checkpoint.pt (a run resumes after its last PPO update saved)."""
        self.progress["wall_seconds"] = time.perf_counter() - self.started
        self.progress["cpu_seconds"] = time.process_time() - self.cpu_started
        save_checkpoint(self.cfg.out, self.state_dict())
        self.saved, self.saved_episode = time.perf_counter(), self.progress["episode"]

    def learned(self):
        """Count the time since the last batch came back as learning (its logging and update)."""
        now = time.perf_counter()
        self.progress["learn_seconds"] += now - self.learning
        self.learning = now

    def end_stage(self):
        """Phase 1, a cycle or the imitation is done: count it and save."""
        self.learned()
        self.progress.update(stage=self.progress["stage"] + 1, stage_episodes=0, successes=[])
        self.save()

    # --- the episodes
    @contextlib.contextmanager
    def playing(self):
        """Around the playing of a batch (Algorithm 1, lines 6-8): save first if it is due (between
        two batches), and count the time as playing."""
        self.learned()
        if time.perf_counter() - self.saved >= self.cfg.checkpoint_seconds:
            self.save()
        start = time.perf_counter()
        yield
        self.learning = time.perf_counter()
        self.progress["sim_seconds"] += self.learning - start

    def log_episode(self, phase, cycle, stats):
        """Count and log one played episode (a row of episodes.csv: Algorithm 1's c and S)."""
        self.progress["episode"] += 1
        self.progress["stage_episodes"] += 1
        self.log.episode({"episode": self.progress["episode"], "phase": phase, "cycle": cycle, **stats})

    # --- the screen
    def announce(self, phase, cycle, learn_master, learn_workers):
        """Name the stage that starts, on the progress bar's line: "cycle 1: Workers"."""
        learns = {(True, True): "joint", (True, False): "Master", (False, True): "Workers"}.get(
            (learn_master, learn_workers), "nothing learns")
        text = f"Phase 1 (1 learner): {learns}" if phase == "phase1" else f"cycle {cycle}: {learns}"
        if self.bar is not None and not self.bar.disable:
            self.bar.set_description(text)
            tqdm.write(text, file=sys.stderr)

    def shorten(self, episodes):
        """The bar's total, less the episodes a stage did not need (Phase 1 that converged early)."""
        if self.bar is not None:
            self.bar.total -= episodes

    @contextlib.contextmanager
    def going(self, total):
        """Around the training loop: the progress bar (`total` episodes); Ctrl-C ends the run with
        one line naming its checkpoint and exit status 130; then summary.json and curves.png."""
        self.bar = self.log.bar = tqdm(total=total, initial=self.progress["episode"], disable=not self.cfg.progress,
                                       dynamic_ncols=True)
        try:
            yield self
        except KeyboardInterrupt:
            self.bar.close()
            self.log.close()
            print(f"\ninterrupted: {self.cfg.out}/checkpoint.pt holds the first {self.saved_episode} episodes; "
                  f"continue with --resume {self.cfg.out}", file=sys.stderr)
            raise SystemExit(130)
        self.bar.close()
        self.log.close()
        self.summary = summarize(self.cfg.out, self.progress)
        atomic_write(f"{self.cfg.out}/summary.json", lambda f: json.dump(self.summary, f, indent=1))
        plot_curves(self.cfg.out)


# --- after the run: summary.json and curves.png ----------------------------------------------------
def read_episodes(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def success_rate(rows, last):
    """The share of successes over the last `last` training episodes of episodes.csv's `rows`:
    Phase 2's (or the imitation's), or Phase 1's where there are none. None without episodes."""
    train = [r for r in rows if r["phase"] != "phase1"] or [r for r in rows if r["phase"] == "phase1"]
    chunk = train[-last:]
    return float(np.mean([int(r["success"]) for r in chunk])) if chunk else None


def summarize(out, progress):
    """summary.json's content: episode and collision counts (Algorithm 1's c, line 10), the
    success rate of the last 100 training episodes, and where the time went (wall seconds, the
    training process's CPU seconds, playing and learning)."""
    rows = read_episodes(f"{out}/episodes.csv")
    p1 = [r for r in rows if r["phase"] == "phase1"]
    p2 = [r for r in rows if r["phase"] != "phase1"]      # Phase 2, or the imitation episodes
    return {"train_episodes": len(p2), "train_collisions": sum(int(r["collision"]) for r in p2),
            "train_successes": sum(int(r["success"]) for r in p2),
            "phase1_episodes": len(p1), "phase1_collisions": sum(int(r["collision"]) for r in p1),
            "phase1_converged": progress["phase1_converged"],
            "last100_success_rate": success_rate(rows, 100),
            "wall_seconds": round(progress["wall_seconds"], 2), "cpu_seconds": round(progress["cpu_seconds"], 2),
            "sim_seconds": round(progress["sim_seconds"], 2),
            "learn_seconds": round(progress["learn_seconds"], 2)}


def moving_average(x, window=20):
    x = np.asarray(x, float)
    out = np.full(len(x), np.nan)
    for i in range(len(x)):
        chunk = x[max(0, i - window + 1):i + 1]
        out[i] = np.nanmean(chunk) if np.isfinite(chunk).any() else np.nan
    return out


def plot_curves(out):
    """curves.png: the paper's Fig. 3 for MAPS (SR, collision rate, reward, ATT; moving average
    20) and the per-update diagnostics (entropies, value losses, |z|)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = read_episodes(f"{out}/episodes.csv")
    with open(f"{out}/updates.jsonl") as f:
        updates = [json.loads(line) for line in f]
    ep = np.arange(1, len(rows) + 1)
    fig, axes = plt.subplots(2, 4, figsize=(16, 7))
    panels = [("success", "success rate"), ("collision", "collision rate"), ("reward", "episode reward"),
              ("travel_time", "travel time [steps]")]
    phase2 = [i for i, r in enumerate(rows) if r["phase"] == "phase2"]
    for ax, (key, label) in zip(axes[0], panels):
        ax.plot(ep, moving_average([float(r[key]) for r in rows]))
        if phase2:
            ax.axvline(phase2[0] + 1, color="grey", ls="--", lw=0.8)
        ax.set(title=f"{label} (moving average 20)", xlabel="episode")
    diag = [("entropy", "policy entropy"), ("value_loss", "value loss"), ("approx_kl", "approx KL")]
    for ax, (key, label) in zip(axes[1], diag):
        for module in ("master", "worker"):
            pts = [(u["episode"], u[f"{module}/{key}"]) for u in updates if f"{module}/{key}" in u]
            if pts:
                ax.plot(*zip(*pts), ".", ms=2, label=module)
        ax.set(title=label, xlabel="episode", yscale="log" if key == "value_loss" else "linear")
        if ax.lines:
            ax.legend()
    pts = [(u["episode"], u["master/z_abs_mean"], u["master/z_spread"]) for u in updates if "master/z_abs_mean" in u]
    if pts:
        e, a, s = zip(*pts)
        axes[1, 3].plot(e, a, ".", ms=2, label="|z| mean")
        axes[1, 3].plot(e, s, ".", ms=2, label="z spread over states")
        axes[1, 3].legend()
    axes[1, 3].set(title="proto-plan (deterministic z)", xlabel="episode")
    fig.tight_layout()
    fig.savefig(f"{out}/curves.png", dpi=80)
    plt.close(fig)
