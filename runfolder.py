"""The plumbing around a training run, shared by train.py, evaluate.py, the baselines and the reports.

Nothing here is the paper's method; it is what every method writes and reads the same way. In
the order a run uses it:

    option, check, add_config_flags   a Config dataclass whose fields carry their help, its
                                      validation, and the CLI over it (one --kebab-case flag a field)
    seed_everything                   Python's, NumPy's and torch's global RNGs
    atomic_write, RunLog, CSV_FIELDS  the run folder's files: episodes.csv (one row per training
                                      episode), updates.jsonl (one line per update), written so
                                      that Ctrl-C never leaves half a file
    save_checkpoint, load_checkpoint  checkpoint.pt, written atomically, loaded with weights_only:
                                      the one loader, whose errors are one line (CheckpointError)
    make_networks, load_run           a MAPS run's Master and Worker rebuilt from its checkpoint alone;
    copy_networks                     ... or copied into another run's (train.py --init-from)
    summarize, plot_curves            summary.json and curves.png, after the run
    read_episodes, moving_average     for the reports that read run folders (experiments, analyses)
"""
import argparse
import csv
import dataclasses
import json
import os
import pickle
import random

import numpy as np
import torch

import env as E
from maps import Master, Worker


# --- a config dataclass and the CLI over it --------------------------------------------------------
def option(default, help):
    """A dataclass field with its one-line help (which names the value's source, STYLE §1.8)."""
    return dataclasses.field(default=default, metadata={"help": help})


def check(checks):
    """Raise ValueError with the message of the first (ok, message) pair that failed (for a
    Config's __post_init__; the CLI turns it into one `error:` line)."""
    for ok, message in checks:
        if not ok:
            raise ValueError(message)


def add_config_flags(parser, cls, defaults=None):
    """One --kebab-case flag per field of the dataclass `cls`; a bool field gets --flag / --no-flag.

    A flag that is not given is absent from the parsed namespace, so `vars(args)` holds exactly
    the values the user gave. --help shows the value a run would use: `defaults` (a preset's
    values) where it names the field, else the field's default.
    """
    defaults = defaults or {}
    for f in dataclasses.fields(cls):
        value = defaults.get(f.name, f.default)
        shown = f" (default: {value})" if value != "" else ""
        kwargs = dict(default=argparse.SUPPRESS, help=(f.metadata["help"] + shown).replace("%", "%%"))
        if isinstance(f.default, bool):
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            kwargs["type"] = type(f.default)
        parser.add_argument("--" + f.name.replace("_", "-"), **kwargs)


def seed_everything(seed):
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


# --- the run folder's files ------------------------------------------------------------------------
CSV_FIELDS = ["episode", "phase", "cycle", "scenario", "success", "collision", "reward",
              "master_reward", "travel_time", "steps"]


def atomic_write(path, write, binary=False):
    """Write via a temporary file and os.replace, so `path` is never half written."""
    tmp = f"{path}.tmp"
    with open(tmp, "wb" if binary else "w") as f:
        write(f)
    os.replace(tmp, path)


class RunLog:
    """episodes.csv and updates.jsonl, appended and flushed line by line; on resume they are cut
    back to what the checkpoint had seen. `bar`, when set, is a tqdm bar that each episode
    advances, showing the success and collision rates of the last 20."""

    def __init__(self, out, episodes=None, updates=None):
        self.episodes_path, self.updates_path = f"{out}/episodes.csv", f"{out}/updates.jsonl"
        if episodes is None:
            atomic_write(self.episodes_path, lambda f: csv.writer(f).writerow(CSV_FIELDS))
            atomic_write(self.updates_path, lambda f: None)
        else:
            self.truncate(episodes, updates)
        self.csv_file = open(self.episodes_path, "a", newline="")
        self.csv = csv.DictWriter(self.csv_file, CSV_FIELDS)
        self.jsonl = open(self.updates_path, "a")
        self.recent = []     # the last 20 episodes, for the progress bar
        self.bar = None

    def truncate(self, episodes, updates):
        with open(self.episodes_path, "rb") as f:    # bytes: keep the csv module's line endings
            lines = f.readlines()[:episodes + 1]
        atomic_write(self.episodes_path, lambda f: f.writelines(lines), binary=True)
        with open(self.updates_path) as f:
            lines = f.readlines()[:updates]
        atomic_write(self.updates_path, lambda f: f.writelines(lines))

    def episode(self, row):
        self.csv.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self.csv_file.flush()
        self.recent = (self.recent + [row])[-20:]
        if self.bar is not None:
            sr = np.mean([r["success"] for r in self.recent])
            cr = np.mean([r["collision"] for r in self.recent])
            self.bar.set_postfix_str(f"{row['phase']} cycle {max(row['cycle'], 0)} SR20 {sr:.2f} CR20 {cr:.2f}")
            self.bar.update()

    def update(self, row):
        self.jsonl.write(json.dumps(row) + "\n")
        self.jsonl.flush()

    def close(self):
        self.csv_file.close()
        self.jsonl.close()


# --- checkpoints -----------------------------------------------------------------------------------
def save_checkpoint(out, state):
    """out/checkpoint.pt, written atomically. `state` holds only tensors, numbers, strings and
    containers of them (and a "config" dict), so it loads with weights_only."""
    atomic_write(f"{out}/checkpoint.pt", lambda f: torch.save(state, f), binary=True)


class CheckpointError(SystemExit):
    """A run folder without a usable checkpoint. A SystemExit, so a script that does not catch it
    ends with one line, `error: <reason>`, and exit status 1, not a traceback; `reason` is the
    line without the `error: ` (train.py's --resume shows it as an argparse error)."""

    def __init__(self, reason):
        super().__init__(f"error: {reason}")
        self.reason = reason


def load_checkpoint(run_dir, algo="maps"):
    """The checkpoint dict of a run folder written by `algo` (config["algo"]; a MAPS config names
    none), loaded with weights_only. CheckpointError if it is missing, unreadable or another's."""
    path = os.path.join(run_dir, "checkpoint.pt")
    name = "MAPS" if algo == "maps" else algo
    if not os.path.isfile(path):
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError) as e:
        raise CheckpointError(f"{path} is not a usable {name} checkpoint: {type(e).__name__}") from None
    if not isinstance(state, dict) or not isinstance(state.get("config"), dict):
        raise CheckpointError(f"{path} is not a usable {name} checkpoint: it holds no config")
    found = state["config"].get("algo", "maps")
    if found != algo:
        raise CheckpointError(f"{path} is not a {name} checkpoint (its config says {found})")
    return state


def make_networks(cfg):
    """Master and Worker as a run's config (a dict, config.json's content) describes them."""
    master = Master(n_max=E.N_MAX, proto_dim=cfg["proto_dim"], log_std_init=cfg.get("log_std_init", 0.0),
                    obs_norm=cfg.get("obs_norm", False), squash=cfg.get("squash", False))
    return master, Worker(proto_dim=cfg["proto_dim"], obs_norm=cfg.get("obs_norm", False),
                          central_value=cfg.get("central_value", False), n_max=E.N_MAX)


def load_run(run_dir):
    """(config dict, Master, Worker) of a MAPS run folder, rebuilt from its checkpoint alone
    (STYLE §5), in eval mode. CheckpointError if the networks do not fit the config."""
    state = load_checkpoint(run_dir)
    try:
        master, worker = make_networks(state["config"])
        master.load_state_dict(state["master"])
        worker.load_state_dict(state["worker"])
    except (RuntimeError, KeyError, TypeError) as e:
        lines = str(e).strip().splitlines() or [type(e).__name__]
        reason = next((l.strip() for l in lines if "size mismatch" in l), lines[0])   # the telling line
        raise CheckpointError(f"{os.path.join(run_dir, 'checkpoint.pt')} is not a usable MAPS checkpoint: "
                              f"{reason}") from None
    return state["config"], master.eval(), worker.eval()


def copy_networks(run_dir, master, worker):
    """Load a MAPS run folder's networks into `master` and `worker` (train.py --init-from); one
    error line if they do not fit."""
    _, source_master, source_worker = load_run(run_dir)
    try:
        master.load_state_dict(source_master.state_dict())
        worker.load_state_dict(source_worker.state_dict())
    except RuntimeError:
        raise SystemExit(f"error: --init-from {run_dir}: its networks do not fit this config "
                         "(proto-dim, obs-norm, squash and central-value must match)") from None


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
    success rate of the last 100 training episodes, and where the time went."""
    rows = read_episodes(f"{out}/episodes.csv")
    p1 = [r for r in rows if r["phase"] == "phase1"]
    p2 = [r for r in rows if r["phase"] != "phase1"]      # Phase 2, or the imitation episodes
    return {"train_episodes": len(p2), "train_collisions": sum(int(r["collision"]) for r in p2),
            "train_successes": sum(int(r["success"]) for r in p2),
            "phase1_episodes": len(p1), "phase1_collisions": sum(int(r["collision"]) for r in p1),
            "phase1_converged": progress["phase1_converged"],
            "last100_success_rate": success_rate(rows, 100),
            "wall_seconds": round(progress["wall_seconds"], 2),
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
    """curves.png: the paper's Fig. 4 for MAPS (SR, collision rate, reward, ATT; moving average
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
