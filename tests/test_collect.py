"""Tests for collect.py: the player processes of train.py --processes N return their
results in job order whoever played them, load the state they are sent, report a failure as one
RuntimeError, and never outlive the main process."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from collect import ProcessPool

REPO = Path(__file__).resolve().parent.parent


class Sleeper:
    """A player whose job n sleeps n milliseconds and returns (n, the state it has, its pid)."""

    def __init__(self):
        self.state = None

    def load(self, state):
        self.state = state

    def play(self, job):
        if job == "fail":
            raise ValueError("this job fails")
        time.sleep(job / 1000)
        return job, self.state, os.getpid()


def test_results_come_in_job_order_from_every_process_with_the_state_they_loaded():
    """Long and short jobs interleaved: results in the order of the jobs, not of completion, all
    played with the state sent before them, by both processes."""
    pool = ProcessPool(2, Sleeper)
    try:
        jobs = [40, 1, 1, 30, 1, 20, 1, 1]
        first = pool.map("state 1", jobs)
        assert [r[:2] for r in first] == [(n, "state 1") for n in jobs]
        assert len({pid for _, _, pid in first}) == 2 and os.getpid() not in {pid for _, _, pid in first}
        assert [r[:2] for r in pool.map("state 2", [5, 5])] == [(5, "state 2")] * 2
    finally:
        pool.close()
    assert not any(p.is_alive() for p in pool.processes)


def test_a_failing_job_is_a_runtime_error_with_the_processes_traceback():
    pool = ProcessPool(2, Sleeper)
    try:
        with pytest.raises(RuntimeError, match="(?s)a player process failed.*ValueError: this job fails"):
            pool.map(None, [1, "fail", 1])
    finally:
        pool.close()


def test_player_processes_exit_when_their_main_process_is_killed():
    """SIGKILL leaves the main process no time to close the pool: the player processes see their pipes
    close (each closed its inherited copies of the other pipes' main ends) and exit."""
    script = ("import sys, time; sys.path.insert(0, 'tests'); from collect import ProcessPool; "
              "from test_collect import Sleeper; pool = ProcessPool(2, Sleeper); pool.map(None, [1, 1]); "
              "print(*(p.pid for p in pool.processes), flush=True); time.sleep(60)")
    main = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, text=True)
    players = [int(pid) for pid in main.stdout.readline().split()]
    assert len(players) == 2
    main.send_signal(signal.SIGKILL)
    main.wait()
    deadline = time.time() + 10
    while players and time.time() < deadline:
        players = [pid for pid in players if alive(pid)]
        time.sleep(0.05)
    for pid in players:             # what a failed test leaves behind
        os.kill(pid, signal.SIGKILL)
    assert not players, "player processes outlived their main process"


def alive(pid):
    """Whether process `pid` still runs (a zombie, dead but not yet reaped by init, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
