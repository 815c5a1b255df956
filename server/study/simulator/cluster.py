"""The simulator's runs on a Dask distributed cluster instead of the local pool (``--dask ADDRESS``;
docs/results.md, "Sweeps on a Dask cluster").

A run is a pure function of (scene, config, seed), so the cluster's workers compute the records the
local pool would, and the Client's ``concurrent.futures`` executor hands them back in the order they
were submitted: a sweep's results do not depend on where it ran. The workers unpickle the job
functions by name, so they must have the same pihr installed. ``distributed`` is the ``cluster``
extra: imported here only, and only when ``--dask`` is given.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import gc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover - typing only
    from distributed import Client

NEEDS_EXTRA = "--dask needs the cluster extra: pip install 'pihr[cluster]'"
CONNECT_TIMEOUT_S = 5.0
"""How long to wait for the scheduler to answer, and then for it to have a worker (seconds): a
wrong address fails in seconds instead of hanging the sweep."""


def add_argument(parser: argparse.ArgumentParser) -> None:
    """``--dask ADDRESS``, alike in ``pihr simulate`` and the sweeps of bench/."""
    parser.add_argument("--dask", metavar="ADDRESS", default=None,
                        help="run on the workers of the Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786) "
                             "instead of local worker processes, with the same results; needs the cluster extra "
                             "and the same pihr on every worker (docs/results.md)")


class ClusterError(RuntimeError):
    """The cluster cannot run the sweep: the extra is missing, the scheduler does not answer, it has
    no worker, or its workers cannot run pihr. The message is one line, naming the address where
    there is one."""


WORKERS_BESIDE_DASK = "--workers is the local pool's; with --dask the cluster's workers run the runs"


def check_workers(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``--workers`` sizes the local pool; beside ``--dask`` it would be silently ignored: refused
    instead (``parser.error``: usage and one line, exit status 2)."""
    if getattr(args, "dask", None) and getattr(args, "workers", None) is not None:
        parser.error(WORKERS_BESIDE_DASK)


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: " + " ".join(str(e).split())


def connect(address: str, timeout: float | None = None) -> Client:
    """A Client of the scheduler at ``address`` (``tcp://host:8786``), or a :class:`ClusterError`
    within ``timeout`` seconds (by default :data:`CONNECT_TIMEOUT_S`)."""
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError(NEEDS_EXTRA) from None
    timeout = CONNECT_TIMEOUT_S if timeout is None else float(timeout)
    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except ValueError as e:  # not an address Dask can read (an unknown scheme, a bad port)
        problem = f"--dask {address}: not a Dask scheduler's address ({_one_line(e)})"
    except (OSError, TimeoutError) as e:
        problem = f"--dask {address}: no Dask scheduler reachable within {timeout:g} s ({_one_line(e)})"
    # The half-made Client sits in a reference cycle with the traceback: collected now, while its
    # event loop runs, it closes at once; left to the interpreter's exit, its close waits twice the
    # timeout on a stopped loop and prints a traceback.
    gc.collect()
    raise ClusterError(problem)


def prepare(client: Client, address: str, setup: Callable[[], object] | None,
            timeout: float | None = None) -> None:
    """Wait for the scheduler's first worker, then run ``setup`` once on every worker connected (in
    place of a process pool's initializer: the runner's thread limits and allocator tuning).

    A worker that joins later misses ``setup``; its BLAS pools are still one thread, since Dask's
    nanny starts every worker with ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS`` and
    ``OPENBLAS_NUM_THREADS`` at 1 (``distributed.nanny.pre-spawn-environ``), and the allocator
    tuning changes speed, never a result."""
    timeout = CONNECT_TIMEOUT_S if timeout is None else float(timeout)
    problem = None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        problem = (f"--dask {address}: the scheduler has no worker after {timeout:g} s "
                   f"(start some: dask worker {address} --nthreads 1)")
    if problem is None and setup is not None:
        try:
            client.run(setup)
        except Exception as e:  # noqa: BLE001 - whatever a worker raised, said in one line
            problem = (f"--dask {address}: a worker could not run pihr's setup ({_one_line(e)}); "
                       "the workers need the same pihr installed")
    if problem:
        raise ClusterError(problem)


@contextmanager
def executor(address: str, setup: Callable[[], object] | None = None,
             timeout: float | None = None) -> Iterator[cf.Executor]:
    """The ``concurrent.futures`` executor of the Dask cluster at ``address``, ``setup`` run on its
    workers first (:func:`prepare`). Its tasks are impure (``pure=False``): each submitted run is
    run, as by a local pool, even where two are alike (Dask would otherwise compute one and hand its
    record, timings and all, to both). On leaving, what is still pending is cancelled (a run given up
    on after its time bound is not waited for) and the Client closed."""
    client = connect(address, timeout)
    try:
        prepare(client, address, setup, timeout)
        pool = client.get_executor(pure=False)
        try:
            yield pool
        finally:
            pool.shutdown(wait=False)
    finally:
        client.close()
