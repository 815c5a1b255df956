"""Where the server makes its decisions: a worker process (the default), a worker thread, or
inline on the event loop (the comparison of ``bench/during_decisions.py``).

A decision job (``pihr.server.session.DecisionJob``) pickles, so a process can make it: there it
holds no interpreter the event loop needs, whereas a thread shares it and the loop waits for the
planner's Python between numpy's calls (a switch interval at a time). One worker either way, so
decisions are made in the order they were asked for. The process is started with ``spawn`` (the
server has threads; forking them is unsafe), warmed up before the server takes connections, and
exits by itself when the server is gone, even killed with SIGKILL.
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import threading
import time
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor

DECISIONS = ("process", "thread", "inline")


PLANNER_NICE = 5
"""The planner process runs this much nicer than the server: where the two share a core, the
event loop (the poses) comes first and the decision takes the rest."""


PRELOAD = ("pihr.server.session.machine",)
"""Imported by the planner process at its start: the module the jobs' functions live in (else
the first job would pay for importing it, a tenth of a second)."""


def _start_worker(parent: int, preload: tuple[str, ...]) -> None:
    """Initializer of the planner process: the jobs' modules imported, nicer than the server
    (``PLANNER_NICE``), and gone as soon as the server that started it is (a SIGKILLed server
    cannot tell its worker to stop)."""
    for name in preload:
        importlib.import_module(name)
    try:
        os.nice(PLANNER_NICE)
    except OSError:  # not allowed here: the same priority as the server
        pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, name="pihr-planner-parent", daemon=True).start()


def planner_executor(decisions: str) -> Executor | None:
    """The executor decisions are made in; None: inline."""
    if decisions not in DECISIONS:
        raise ValueError(f"decisions must be one of {', '.join(DECISIONS)}, not {decisions!r}")
    if decisions == "process":
        return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_start_worker, initargs=(os.getpid(), PRELOAD))
    if decisions == "thread":
        return ThreadPoolExecutor(max_workers=1, thread_name_prefix="pihr-planner")
    return None
