"""Sweeps on a Dask cluster (issue 19): a LocalCluster started here runs ``run_many``, ``pihr simulate``
and the stability sweep with the local pool's results, in its order; its futures keep a run's time
bound; and a missing extra, an address where no scheduler listens or ``--workers`` beside ``--dask``
is refused in one line, before any work.

The cluster's workers are processes (``processes=True``), as on a real cluster: each job, its scene
factory and config are pickled to another interpreter that imports pihr itself, and the workers'
setup (thread limits, allocator) changes their processes, not this one. Thread workers would start
faster but pickle nothing and would apply ``limit_threads`` to the test process for good. Starting
two worker processes takes a few seconds, once for the module."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from concurrent.futures import TimeoutError as FutureTimeout

import pytest

pytest.importorskip("distributed")

from pihr.bench import stability
from pihr.server.cli import main
from pihr.server.engine import Thresholds
from pihr.server.study.simulator import cluster
from pihr.server.study.simulator.runner import GeneratedScene, RunConfig, run_many

SCENE = GeneratedScene("U", 5, Thresholds.preset("T2"))
CONFIGS = [RunConfig("pihr"), RunConfig("cc1")]
SEEDS = range(3)
TIMING = {"decision_ms", "decision_times_ms", "seconds", "max_decision_ms"}
"""Figures that are times on the machine that ran them: the only ones allowed to differ."""
CLI = ["simulate", "--generate", "U", "--seeds", "3", "--moves", "5", "--methods", "pihr,cc1", "--no-progress"]
QUIET = {"host": "127.0.0.1", "dashboard_address": None, "scheduler_kwargs": {"dashboard_address": "127.0.0.1:0"}}
"""A LocalCluster on loopback without a dashboard, its scheduler's HTTP routes on a free port (not
8787, which another cluster on this machine may hold)."""
STABILITY_CELLS = [stability.Cell("grid", {"angular": 15, "translation": 1.2, "props": 3}),
                   stability.Cell("placement_noise_m", {"placement_noise_m": 0.02})]


def untimed(value):
    """``value`` without its timing figures, at any depth."""
    if isinstance(value, dict):
        return {k: untimed(v) for k, v in value.items() if k not in TIMING}
    if isinstance(value, list):
        return [untimed(v) for v in value]
    return value


def free_address() -> str:
    """A loopback address nothing listens on (a port the OS just handed out, then let go)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp://127.0.0.1:{port}"


@pytest.fixture(scope="module")
def pooled() -> dict:
    """The local pool's figures, made before the cluster starts (so that no pool forks this process
    while the cluster's threads run in it)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(stability, "cells", lambda: STABILITY_CELLS)
        sweep = stability.run(seeds=1, moves=4, workers=2, job_timeout=120, decision_bound=1e6)
    return {"runs": run_many(SCENE, CONFIGS, SEEDS, workers=2, progress=False), "stability": sweep}


@pytest.fixture(scope="module")
def address(pooled) -> str:
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit=0, **QUIET) as c:
        yield c.scheduler_address


def _threads_limited() -> bool:
    from pihr.server import runtime
    return runtime._limited


def test_the_cluster_runs_what_the_local_pool_runs_in_its_order(pooled, address):
    local = pooled["runs"]
    remote = run_many(SCENE, CONFIGS, SEEDS, progress=False, dask=address)
    assert [(r["method"], r["seed"]) for r in remote] == [(c.condition, s) for c in CONFIGS for s in SEEDS]
    assert untimed(remote) == untimed(local)
    assert untimed(local[0]) != untimed(local[1]) != untimed(local[3])  # seeds and methods differ: a real check
    assert all(r["decision_ms"]["decisions"] == 10 for r in remote)  # 5 moves: a pick and a place each


def test_the_setup_ran_on_every_worker(address):
    run_many(SCENE, CONFIGS[:1], SEEDS[:1], progress=False, dask=address)
    client = cluster.connect(address)
    try:
        limited = client.run(_threads_limited)
    finally:
        client.close()
    assert len(limited) == 2 and all(limited.values()), limited


def test_simulate_on_the_cluster_gives_the_local_reset_rates(address, tmp_path, capsys):
    here, there = tmp_path / "local.json", tmp_path / "dask.json"
    # Locally in this process (--workers 1): no pool forks it while the cluster's threads run here.
    assert main([*CLI, "--workers", "1", "--json", str(here)]) == 0
    assert main([*CLI, "--dask", address, "--json", str(there)]) == 0
    local, remote = json.loads(here.read_text()), json.loads(there.read_text())
    assert [r["reset_rate"] for r in remote["runs"]] == [r["reset_rate"] for r in local["runs"]]
    assert {m: s["reset_rate"] for m, s in remote["summary"].items()} == \
        {m: s["reset_rate"] for m, s in local["summary"].items()}
    assert untimed(remote["runs"]) == untimed(local["runs"]) and len(remote["runs"]) == 6


def test_the_stability_sweep_on_the_cluster_is_the_local_one(pooled, address, monkeypatch):
    monkeypatch.setattr(stability, "cells", lambda: STABILITY_CELLS)
    remote = stability.run(seeds=1, moves=4, workers=None, job_timeout=120, decision_bound=1e6, dask=address)
    assert remote["problems"] == [] and remote["runs"] == len(STABILITY_CELLS) * len(stability.METHODS)
    assert untimed(remote["cells"]) == untimed(pooled["stability"]["cells"])
    assert all(row[m]["runs"] == 1 for row in remote["cells"] for m in stability.METHODS)


def test_a_cluster_future_keeps_the_per_run_time_bound(address):
    """The stability sweep's bound (``fut.result(timeout=...)``) on a cluster future: a run still
    going at the bound is given up on, as with the local pool (leaving the pool cancels it)."""
    with stability._pool(None, address) as pool:
        slow = pool.submit(time.sleep, 3.0)  # cannot be done within the bound below
        with pytest.raises(FutureTimeout):
            slow.result(timeout=0.05)
        assert pool.submit(sum, [1, 2, 3]).result(timeout=60) == 6  # the other worker still answers


def test_workers_without_the_code_fail_at_the_start_in_one_line(address, tmp_path, monkeypatch):
    """A setup the workers cannot import (as where a worker lacks pihr): refused before any run."""
    (tmp_path / "only_in_this_process.py").write_text("def setup():\n    return None\n")
    monkeypatch.syspath_prepend(str(tmp_path))  # here only: the workers were started before
    from only_in_this_process import setup
    client = cluster.connect(address)
    try:
        with pytest.raises(cluster.ClusterError) as e:
            cluster.prepare(client, address, setup)
    finally:
        client.close()
    message = str(e.value)
    assert message.startswith(f"--dask {address}: a worker could not run pihr's setup (") and "\n" not in message
    assert "only_in_this_process" in message and message.endswith("the workers need the same pihr installed")


def test_a_scheduler_without_workers_is_refused_instead_of_waited_on(monkeypatch):
    from distributed import LocalCluster
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 0.5)
    with LocalCluster(n_workers=0, processes=False, protocol="tcp://", **QUIET) as empty, \
            pytest.raises(cluster.ClusterError) as e:
        run_many(SCENE, CONFIGS, SEEDS, dask=empty.scheduler_address)
    assert str(e.value) == (f"--dask {empty.scheduler_address}: the scheduler has no worker after 0.5 s "
                            f"(start some: dask worker {empty.scheduler_address} --nthreads 1)")


def test_an_address_without_a_scheduler_fails_in_one_line_naming_it(monkeypatch, tmp_path):
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    nowhere = free_address()
    out = tmp_path / "never.json"
    with pytest.raises(SystemExit) as e:
        main([*CLI, "--dask", nowhere, "--json", str(out)])
    message = str(e.value)
    assert message.startswith(f"pihr: --dask {nowhere}: no Dask scheduler reachable within 1 s"), message
    assert "\n" not in message
    assert not out.exists()  # refused before any work
    with pytest.raises(SystemExit) as e:
        main([*CLI, "--dask", "nonsense://10.0.0.5:8786", "--json", str(out)])
    assert str(e.value).startswith("pihr: --dask nonsense://10.0.0.5:8786: not a Dask scheduler's address (")
    assert "\n" not in str(e.value) and not out.exists()


WITHOUT_DISTRIBUTED = """
import sys
sys.modules["distributed"] = None  # import distributed now raises ImportError, as where it is not installed
from pihr.server.cli import main
from pihr.server.study.simulator import cluster, run_many
try:
    run_many(None, [], [], dask="tcp://127.0.0.1:8786")
except cluster.ClusterError as e:
    print(e)
main(sys.argv[1:])
"""


def test_without_the_cluster_extra_dask_says_what_to_install(tmp_path):
    """In a process of its own: hiding ``distributed`` here would hide it from the cluster running in
    this one."""
    out = tmp_path / "never.json"
    done = subprocess.run([sys.executable, "-c", WITHOUT_DISTRIBUTED, *CLI, "--dask", "tcp://127.0.0.1:8786",
                           "--json", str(out)], check=False, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done
    assert done.stdout == "--dask needs the cluster extra: pip install 'pihr[cluster]'\n"
    assert done.stderr == "pihr: --dask needs the cluster extra: pip install 'pihr[cluster]'\n"
    assert not out.exists()


def test_workers_beside_dask_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main([*CLI, "--dask", "tcp://127.0.0.1:8786", "--workers", "2"])
    assert str(e.value) == "pihr: --workers is the local pool's; with --dask the cluster's workers run the runs"
    with pytest.raises(SystemExit) as e:
        stability.main(["--dask", "tcp://127.0.0.1:8786", "--workers", "2", "--out", str(tmp_path)])
    assert e.value.code == 2 and cluster.WORKERS_BESIDE_DASK in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # refused before any work
