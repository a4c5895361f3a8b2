"""Tests for runfolder.py: the run-folder guard (a run is never overwritten without --force, and a
run being written has no summary.json), the one checkpoint loader and its one-line errors,
resuming only a consistent folder, and the success rate the summaries report."""
import pytest
import torch

import runfolder as R


def test_a_missing_checkpoint_is_one_error_line_as_a_system_exit(tmp_path):
    """CheckpointError is a SystemExit (cli.InputError), never a traceback: an entry point prints
    its `error: ...` line and exits 2 (tests/test_cli.py runs them)."""
    with pytest.raises(SystemExit) as exit_:
        R.load_checkpoint(tmp_path)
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
    with pytest.raises(R.CheckpointError) as error:
        R.load_checkpoint(tmp_path)
    assert error.value.reason == f"{path} {reason}"


def test_a_checkpoint_of_another_method_is_refused_by_name(tmp_path):
    """The loader checks config["algo"]: MAPS (which writes none) and each baseline read only their own."""
    R.save_checkpoint(tmp_path, {"config": {"algo": "qmixwd"}, "agent": {}})
    assert R.load_checkpoint(tmp_path, "qmixwd")["config"] == {"algo": "qmixwd"}
    with pytest.raises(R.CheckpointError, match="is not a MAPS checkpoint"):
        R.load_checkpoint(tmp_path)
    with pytest.raises(R.CheckpointError, match="is not a vn-maddpg checkpoint"):
        R.load_checkpoint(tmp_path, "vn-maddpg")


def test_success_rate_is_over_the_last_training_episodes_phase1_only_without_phase2():
    rows = [{"phase": "phase1", "success": "1"}] * 3 + [{"phase": "phase2", "success": s} for s in "0011"]
    assert R.success_rate(rows, 2) == 1.0 and R.success_rate(rows, 100) == 0.5
    assert R.success_rate(rows[:3], 100) == 1.0 and R.success_rate([], 100) is None
