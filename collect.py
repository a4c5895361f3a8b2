"""A pool of player processes that play jobs with their own copy of a player (train.py --processes N).

    pool = ProcessPool(2, make_player)      # each process calls make_player() once
    results = pool.map(state, jobs)         # every process loads `state`, then plays jobs
    pool.close()

train.py hands it the episodes of one PPO batch: each process builds its own player
(its envs and networks) once, loads the current networks before every batch (`state`: a few
hundred KB) and is given one job at a time, the next as soon as it returns the last, so a long
episode does not hold the others up. The results come back in the order of `jobs`, whichever
process played which: a caller whose jobs carry their own random streams cannot tell how many
processes there were. A player is any object with `load(state)` and `play(job)`; nothing here
knows about cars or PPO, and nothing here is the paper's (MAPS trains on one process).

Messages are pickled by the standard pickle (tensors travel by value), not by multiprocessing's
ForkingPickler, which would pass tensors through shared memory. The player processes ignore SIGINT: Ctrl-C
reaches the whole process group, and only the main process decides what happens (train.py keeps
its checkpoint and closes the pool). A player process stops when its pipe closes: when the pool is closed,
or when the main process is gone, killed or not (a forked one first closes the main process's
ends of the pipes it inherited, or they would keep its own pipe open). One whose player raises
sends the traceback, and map raises it as a RuntimeError.
"""
import multiprocessing
import pickle
import signal
import traceback
from multiprocessing.connection import wait


def send(conn, message):
    conn.send_bytes(pickle.dumps(message))


def serve(conn, make_player, inherited):
    """A player process: build the player, then load states and play jobs until the pipe closes.
    inherited: the main process's pipe ends that a forked player process holds copies of."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for other in inherited:
        other.close()
    try:
        player = make_player()
    except Exception:
        send(conn, ("failed", traceback.format_exc()))
        return
    while True:
        try:
            kind, payload = pickle.loads(conn.recv_bytes())
        except Exception:            # closed (or cut mid-message by an interrupted main): done
            return
        try:
            if kind == "load":       # no reply: a failure is the answer to the next job
                player.load(payload)
                continue
            reply = ("done", player.play(payload))
        except Exception:
            reply = ("failed", traceback.format_exc())
        try:
            send(conn, reply)
        except OSError:              # the main process has closed the pipe meanwhile
            return


class ProcessPool:
    """n player processes, each with the player that make_player() builds in it (forked where the
    platform can, else spawned: then make_player must be picklable)."""

    def __init__(self, n, make_player):
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        context = multiprocessing.get_context(method)
        self.conns, self.processes = [], []
        for _ in range(n):
            parent, child = context.Pipe()
            inherited = self.conns + [parent] if method == "fork" else []
            process = context.Process(target=serve, args=(child, make_player, inherited), daemon=True)
            process.start()
            child.close()
            self.conns.append(parent)
            self.processes.append(process)

    def map(self, state, jobs):
        """[player.play(job) for job in jobs], played by the processes after each loaded `state`."""
        message = pickle.dumps(("load", state))
        for conn in self.conns:
            conn.send_bytes(message)
        results, todo, busy, idle = [None] * len(jobs), list(enumerate(jobs))[::-1], {}, list(self.conns)
        while todo or busy:
            while todo and idle:
                conn, (n, job) = idle.pop(), todo.pop()
                send(conn, ("play", job))
                busy[conn] = n
            for conn in wait(list(busy)):
                try:
                    kind, value = pickle.loads(conn.recv_bytes())
                except EOFError:
                    raise RuntimeError("a player process died") from None
                if kind == "failed":
                    raise RuntimeError(f"a player process failed:\n{value}")
                results[busy.pop(conn)] = value
                idle.append(conn)
        return results

    def close(self):
        """Close the pipes, so every player process stops (one busy with a job finishes it first; after
        5 s it is terminated)."""
        for conn in self.conns:
            conn.close()
        for process in self.processes:
            process.join(5)
            if process.is_alive():
                process.terminate()
                process.join()
