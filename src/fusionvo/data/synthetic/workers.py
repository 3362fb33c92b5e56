"""Worker processes for the writer: fresh interpreters that import only the generator.

``multiprocessing``'s spawn start re-runs the caller's ``__main__`` in every worker (a training script
or a benchmark imports torch and Lightning there: seconds and hundreds of MB per worker). These workers
are ``python -c`` with the parent's ``sys.path``; they take one JSON task per stdin line and answer one
line per task on stdout. Fresh processes, not forks: a fork would inherit the parent's OpenMP/OpenCV
thread pools (held locks included) and can deadlock once the parent ran torch or cv2.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import traceback
from collections.abc import Callable, Sequence

_BOOT = f"import json, sys; sys.path[:] = json.loads(sys.argv[1]); from {__name__} import serve; serve()"


def serve() -> None:
    """Worker loop: each stdin line is a task for ``writer._render_chunk``; reply ``ok N`` or ``error TB``."""
    import cv2

    from .writer import _render_chunk

    cv2.setNumThreads(1)
    # Replies go to a private copy of stdout; anything else printed goes to stderr.
    replies = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    sys.stdout = sys.stderr
    try:
        for line in sys.stdin:
            try:
                reply = f"ok {_render_chunk(tuple(json.loads(line)))}"
            except Exception:
                reply = "error " + json.dumps(traceback.format_exc())
            replies.write(reply + "\n")
            replies.flush()
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: the parent reports it
        pass


def run_tasks(tasks: Sequence[tuple], workers: int, on_done: Callable[[int], None]) -> None:
    """Run ``tasks`` on ``workers`` processes (each takes the next task when it is free).

    ``on_done(frames)`` is called in this thread as each task finishes; a failed task raises
    RuntimeError with the worker's traceback. The workers are ended when this returns or raises.
    """
    todo: queue.SimpleQueue = queue.SimpleQueue()
    for task in tasks:
        todo.put(task)
    results: queue.SimpleQueue = queue.SimpleQueue()
    procs = [
        subprocess.Popen([sys.executable, "-c", _BOOT, json.dumps(sys.path)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
        for _ in range(workers)
    ]

    def feed(proc: subprocess.Popen) -> None:
        # One thread per worker: hand it a task, wait for its answer, repeat until none are left.
        try:
            while True:
                try:
                    task = todo.get_nowait()
                except queue.Empty:
                    break
                proc.stdin.write(json.dumps(task) + "\n")
                proc.stdin.flush()
                reply = proc.stdout.readline()
                if not reply.startswith("ok "):
                    # An error reply carries the traceback; no reply at all means the worker has exited.
                    detail = json.loads(reply[6:]) if reply.startswith("error ") else (
                        f"unexpected reply {reply!r}" if reply else f"exited with code {proc.wait()}")
                    raise RuntimeError(f"synthetic worker failed on task {task}:\n{detail}")
                results.put(int(reply[3:]))
            proc.stdin.close()
        except Exception as error:  # OSError too: the worker died (or was ended)
            results.put(error)

    try:
        for proc in procs:
            threading.Thread(target=feed, args=(proc,), daemon=True).start()
        for _ in range(len(tasks)):
            done = results.get()
            if isinstance(done, Exception):
                raise done
            on_done(done)
        for proc in procs:
            proc.wait()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
