"""The Ray executor on a real cluster: a head and two worker nodes on loopback, started here
and stopped afterwards. Its tables equal the local executor's bit for bit (but for wall
time); a worker killed while it holds a block, and a driver killed mid-sweep, lose no row
and write none twice; failing blocks are reported with their cells."""

import csv
import dataclasses
import glob
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest

import mixioc
from mixioc.core.methods import METHODS
from mixioc.experiments.config import Cell, SearchConfig, SweepConfig
from mixioc.experiments.executors import BlockFailure, RayExecutor
from mixioc.experiments.search import search
from mixioc.experiments.sweep import _cell_key, run_sweep
from mixioc.tasks import PendulumTask

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

# One worker of a parallel run (`make test`: pytest-xdist, --dist loadgroup) holds every test
# here, so two clusters never start side by side.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ray")]

TESTS = Path(__file__).parent


def _tiny():
    # The kernel baseline at N = 200 solves a system whose rounding follows the BLAS thread
    # count: a worker with Ray's default of one thread would differ from this process.
    return SweepConfig(task=PendulumTask(expert_grid=51), n_pairs=(30, 200),
                       seeds=(0,), suboptimal_fractions=(0.1,), episodes=4,
                       methods=("iocfdmq", "iocfod-kernel"),
                       fit=mixioc.FitConfig(max_steps=100, check_every=50))


def _rows(path):
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def _without_timing(rows):
    return [{k: v for k, v in r.items() if k != "fit_seconds"} for r in rows]


@pytest.fixture(scope="module")
def cluster():
    with warnings.catch_warnings():  # Ray's fork + exec, which JAX warns about
        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
        head = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
        for _ in range(2):
            head.add_node(num_cpus=1)
        head.wait_for_nodes()
    yield head
    if ray.is_initialized():
        ray.shutdown()
    head.shutdown()


_DRIVER = """
import sys
sys.path.insert(0, sys.argv[2])
import jax
jax.config.update("jax_compilation_cache_dir", sys.argv[3])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
import test_ray
from mixioc.experiments.executors import LocalExecutor, RayExecutor
from mixioc.experiments.sweep import run_sweep
# One block at a time on Ray too, so that a kill falls between two blocks.
executor = RayExecutor(workers=1) if sys.argv[4] == "ray" else LocalExecutor()
run_sweep(test_ray._tiny(), sys.argv[1], progress=False, executor=executor)
"""


def _driver(out, cache, executor):
    return [sys.executable, "-c", _DRIVER, str(out), str(TESTS), str(cache), executor]


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    """A persistent compilation cache that the local run fills and the workers read (the
    driver hands its setting to them), so each test does not compile the sweep again."""
    cache = tmp_path_factory.mktemp("jax-cache")
    import jax

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {name: getattr(jax.config, name) for name in names}
    jax.config.update(names[0], str(cache))
    jax.config.update(names[1], 0)
    yield cache
    for name, value in before.items():
        jax.config.update(name, value)


@pytest.fixture(scope="module")
def local_table(tmp_path_factory, compiled):
    """The local executor's table, made in a fresh process."""
    out = tmp_path_factory.mktemp("local")
    subprocess.run(_driver(out, compiled, "local"), check=True, timeout=300)
    return _rows(out / "results.csv")


def _block_workers() -> list[int]:
    """Processes of this machine that are running one of the executor's blocks (Ray titles
    a worker after the task it runs)."""
    pids = []
    for path in glob.glob("/proc/[0-9]*/cmdline"):
        try:
            with open(path, "rb") as stream:
                title = stream.read().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if title.startswith("ray::_run_remote"):
            pids.append(int(path.split("/")[2]))
    return pids


def test_a_sweep_on_the_cluster_writes_the_local_table_though_a_worker_is_killed(
        cluster, local_table, tmp_path):
    """The tiny sweep on two worker nodes, one of whose workers is killed while it holds a
    block: complete, no cell twice, and the local executor's table but for wall time."""
    killed = []

    def kill_one():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            for pid in _block_workers():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                break
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one)
    with RayExecutor(address=cluster.address) as executor:
        assert ray.cluster_resources()["CPU"] == 2  # two worker nodes, none on the head
        killer.start()
        run_sweep(_tiny(), tmp_path, progress=False, executor=executor)
        killer.join()
    assert killed, "no worker was seen holding a block"
    rows = _rows(tmp_path / "results.csv")
    keys = [_cell_key(r) for r in rows]
    assert len(keys) == len(set(keys)) == len(_tiny().cells())  # complete, none twice
    assert _without_timing(rows) == _without_timing(local_table)
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_driver_killed_mid_sweep_resumes_to_the_same_table(compiled, local_table, tmp_path):
    # Its own local cluster (the CLI's default), not the module's: killing the driver takes
    # the cluster it started with it.
    argv = _driver(tmp_path / "run", compiled, "ray")
    results = tmp_path / "run" / "results.csv"
    process = subprocess.Popen(argv)
    deadline = time.time() + 240
    while time.time() < deadline and process.poll() is None:
        if results.exists() and len(_rows(results)) >= 1:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    partial = _rows(results)
    assert 0 < len(partial) < len(_tiny().cells()), len(partial)
    subprocess.run(argv, check=True, timeout=300)
    assert _without_timing(_rows(results)) == _without_timing(local_table)


def test_a_search_on_the_cluster_chooses_as_the_local_one(cluster, compiled, monkeypatch):
    grid = ((("learning_rate", 1e-3),), (("learning_rate", 3e-3),))
    monkeypatch.setitem(METHODS, "iocfod", dataclasses.replace(METHODS["iocfod"],
                                                               search_grid=grid))
    config = dataclasses.replace(_tiny(), methods=("iocfod",))
    protocol = SearchConfig(n_pairs=(30, 40), seeds=(5,), episodes=3)
    local = search(config, protocol, progress=False)
    with RayExecutor(address=cluster.address) as executor:
        remote = search(config, protocol, progress=False, executor=executor)
    assert remote == local
    assert [row["n_pairs"] for row in remote["table"]] == [30, 30, 40, 40]


def test_failing_blocks_are_reported_with_their_cells_after_the_others(cluster, compiled):
    blocks = [[Cell("iocfdmq", 0.1, n, 0), Cell("bc", 0.0, n, 0)]
              for n in (30, 40, 50)]

    def raises_at_40(cells):  # nested, so Ray ships it by value
        if cells[0].n_pairs == 40:
            raise ValueError("no pairs like these")
        return cells[0].n_pairs

    with pytest.raises(BlockFailure) as failure:
        done = []
        for _, result in RayExecutor(address=cluster.address).map(raises_at_40, blocks):
            done.append(result)
    assert sorted(done) == [30, 50]
    [(cells, error)] = failure.value.failures
    assert cells == blocks[1] and error == "ValueError: no pairs like these"
    message = str(failure.value)
    assert "N = 40: iocfdmq 0.10 seed 0, bc 0.00 seed 0: ValueError" in message

    def dies_at_50(cells):  # the worker itself dies on every try
        if cells[0].n_pairs == 50:
            os._exit(1)
        return cells[0].n_pairs

    with pytest.raises(BlockFailure) as failure:
        done = [r for _, r in RayExecutor(address=cluster.address, retries=1).map(
            dies_at_50, blocks)]
    [(cells, error)] = failure.value.failures
    assert cells == blocks[2] and ("died" in error.lower() or "crash" in error.lower())


def test_reproduce_runs_on_the_cluster_from_the_command_line(cluster, compiled, tmp_path,
                                                             capsys):
    from mixioc.cli import main

    out = tmp_path / "sweep"
    # One N, one block: what is tested is the command line's path to the cluster, and each
    # block compiles its own program on the workers.
    assert main(["reproduce", "pendulum", "--n-pairs", "30", "--seeds", "0", "--methods",
                 "iocfdmq", "--suboptimal-fractions", "0.1", "--episodes", "2", "--max-steps",
                 "50", "--no-progress", "--out", str(out), "--executor", "ray", "--address",
                 cluster.address]) == 0
    rows = _rows(out / "results.csv")
    assert [(r["method"], r["n_pairs"]) for r in rows] == [("iocfdmq", "30")]
    assert str(out / "table.md") in capsys.readouterr().out
    # Connected to one cluster, an executor asked for another is refused, not redirected.
    with RayExecutor(address=cluster.address):
        with pytest.raises(mixioc.MixiocError, match="already connected"):
            list(RayExecutor(address="127.0.0.1:9").map(len, [[1]]))


def test_bad_executor_settings_are_refused_in_one_line(monkeypatch, capsys):
    if ray.is_initialized():
        ray.shutdown()
    for bad in ({"workers": 0}, {"retries": -1}, {"cpus_per_block": 0},
                {"address": "nowhere"}):
        with pytest.raises(mixioc.MixiocError):
            RayExecutor(**bad)
    with pytest.raises(mixioc.MixiocError, match="no Ray cluster answers at 127.0.0.1:9"):
        list(RayExecutor(address="127.0.0.1:9").map(len, [[1]]))
    from mixioc.cli import main

    for argv, message in (
            (["--address", "auto"], "--address is for --executor ray"),
            (["--executor", "ray", "--address", "127.0.0.1:9"], "no Ray cluster answers"),
            (["--executor", "ray", "--address", "nowhere"], "expected auto, HOST:PORT")):
        assert main(["reproduce", "pendulum", "--quick", "--out", "unused", *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert not Path("unused").exists()
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(mixioc.MixiocError, match=r"pip install -e '\.\[ray\]'"):
        list(RayExecutor().map(len, [[1]]))
