"""Tests for train.py's run folder: the run-folder guard (a run is never overwritten without --force, and a
run being written has no summary.json), the one checkpoint loader and its one-line errors,
resuming only a consistent folder, and the success rate the summaries report."""
import pytest
import torch

import train


def test_a_missing_checkpoint_is_one_error_line_as_a_system_exit(tmp_path):
    """CheckpointError is a SystemExit (train.InputError), never a traceback: an entry point prints
    its `error: ...` line and exits 2 (tests/test_cli.py runs them)."""
    with pytest.raises(SystemExit) as exit_:
        train.load_checkpoint(tmp_path)
    assert exit_.value.code == f"error: no checkpoint at {tmp_path / 'checkpoint.pt'}"
    assert exit_.value.reason == f"no checkpoint at {tmp_path / 'checkpoint.pt'}"


@pytest.mark.parametrize("content, reason", [
    (b"garbage\n", "is not a usable MAPS checkpoint: UnpicklingError"),
    (None, "is not a usable MAPS checkpoint: it holds no config"),         # a tensor, no dict
])
def test_an_unreadable_checkpoint_is_one_error_line(content, reason, tmp_path):
    path = tmp_path / "checkpoint.pt"
    if content is None:
        torch.save(torch.zeros(3), path)
    else:
        path.write_bytes(content)
    with pytest.raises(train.CheckpointError) as error:
        train.load_checkpoint(tmp_path)
    assert error.value.reason == f"{path} {reason}"


def test_a_checkpoint_of_another_method_is_refused_by_name(tmp_path):
    """The loader checks config["algo"]: MAPS (which writes none) and each baseline read only their own."""
    train.save_checkpoint(tmp_path, {"config": {"algo": "qmixwd"}, "agent": {}})
    assert train.load_checkpoint(tmp_path, "qmixwd")["config"] == {"algo": "qmixwd"}
    with pytest.raises(train.CheckpointError, match="is not a MAPS checkpoint"):
        train.load_checkpoint(tmp_path)
    with pytest.raises(train.CheckpointError, match="is not a vn-maddpg checkpoint"):
        train.load_checkpoint(tmp_path, "vn-maddpg")


def test_success_rate_is_over_the_last_training_episodes_phase1_only_without_phase2():
    rows = [{"phase": "phase1", "success": "1"}] * 3 + [{"phase": "phase2", "success": s} for s in "0011"]
    assert train.success_rate(rows, 2) == 1.0 and train.success_rate(rows, 100) == 0.5
    assert train.success_rate(rows[:3], 100) == 1.0 and train.success_rate([], 100) is None


# --- the run-folder guard -------------------------------------------------------------------------
def test_check_out_takes_a_new_or_empty_folder_and_refuses_one_that_holds_anything(tmp_path):
    """A new run never writes over a finished one (or anything else) unless
    --force; a folder to be made is checked where it would be made. Nothing is written."""
    train.check_out(str(tmp_path / "new" / "run"))
    train.check_out(str(tmp_path))                               # empty
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(train.InputError, match="already holds a finished run"):
        train.check_out(str(tmp_path))
    train.check_out(str(tmp_path), force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_start_run_removes_the_old_runs_files_summary_first_and_keeps_the_rest(tmp_path, monkeypatch):
    """The first file to go is summary.json, so a run cut short at any point of
    the overwrite is not taken for finished; files that are not a run's stay."""
    for name in train.RUN_FILES + ("notes.txt",):
        (tmp_path / name).write_text("old")
    removed, remove = [], train.os.remove
    monkeypatch.setattr(train.os, "remove", lambda path: (removed.append(path), remove(path)))
    train.start_run(str(tmp_path))
    assert removed[0] == str(tmp_path / "summary.json") and len(removed) == len(train.RUN_FILES)
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]
    (tmp_path / "summary.json").write_text("old")
    (tmp_path / "checkpoint.pt").write_text("old")
    train.start_run(str(tmp_path), resume=True)                  # a resumed run: only summary.json goes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt", "notes.txt"]


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary_one(tmp_path):
    """A full disk (here: a write that raises OSError) never leaves half a file, names the file,
    and does not leave checkpoint.pt.tmp to fill the disk further."""
    path = tmp_path / "summary.json"
    path.write_text("old")

    def full(f):
        f.write("new, half")
        raise OSError(28, "No space left on device")
    with pytest.raises(OSError) as error:
        train.atomic_write(str(path), full)
    assert error.value.filename == str(path) and error.value.strerror == "No space left on device"
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_the_loader_checks_the_config_against_the_methods_config(tmp_path):
    """A config with a setting the method does not have, or a value it
    does not take, is one line that names the setting, not the flag."""
    train.save_checkpoint(tmp_path, {"config": {"learners": 3, "proto_dim": 4, "speed": 9}})
    with pytest.raises(train.CheckpointError, match="its config has an unknown setting 'speed'"):
        train.load_checkpoint(tmp_path)
    train.save_checkpoint(tmp_path, {"config": {"learners": 3, "clip_range": float("nan")}})
    with pytest.raises(train.CheckpointError, match="its config's clip_range must be a finite number, got nan"):
        train.load_checkpoint(tmp_path)
    train.save_checkpoint(tmp_path, {"config": {"proto_dim": 4}})
    assert train.load_checkpoint(tmp_path)["config"] == {"proto_dim": 4, "lockstep": 1}   # the rest: Config's defaults,
    # but a config from before --lockstep existed was played one episode at a time
    with pytest.raises(train.CheckpointError, match="its config has no 'learners'"):
        train.load_checkpoint(tmp_path, needs=("learners",))


@pytest.mark.parametrize("name", ["processes", "workers"])
def test_a_config_that_names_its_player_processes_still_loads_and_resumes(name, tmp_path):
    """Runs once played a batch's episodes in several processes (the setting `processes`, earlier
    `workers`). Their numbers never depended on it, so a checkpoint whose config names it loads
    without it, and --resume continues the run in one process (with lockstep 1 where the config
    has none, as it was played)."""
    train.save_checkpoint(tmp_path, {"config": {"proto_dim": 4, name: 2}})
    assert train.load_checkpoint(tmp_path)["config"] == {"proto_dim": 4, "lockstep": 1}
    assert train.resumed_config(str(tmp_path), train.Config) == train.Config(proto_dim=4, lockstep=1, out=str(tmp_path))
    train.save_checkpoint(tmp_path, {"config": {"proto_dim": 4, "lockstep": 32, name: 1}})
    assert train.load_checkpoint(tmp_path)["config"] == {"proto_dim": 4, "lockstep": 32}
