"""Where a sweep's blocks run: in this process, a few at a time on threads, or on a Ray cluster.

A block is the unit that the engine batches anyway (one compiled program per trainer for all
its fits), and `run_block` is a pure function of (config, task data, cells). An executor only
decides where blocks run; it yields (block, result) as each finishes, in any order, and the
caller's `ResultTable` keeps rows sorted and refuses duplicates, so the table a sweep writes
is the same whichever executor ran it, and a sweep interrupted under one resumes under the
other.
"""

from __future__ import annotations

import contextlib
import os
import queue
import socket
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Protocol

from mixioc.core.errors import MixiocError
from mixioc.tasks.stepping import available_cpus

__all__ = ["BlockFailure", "Executor", "LocalExecutor", "RayExecutor", "describe_cells"]


class Executor(Protocol):
    """What runs a sweep's blocks: `map(function, blocks)` yields (block, function(block))
    for every block, in any order."""

    def map(self, function: Callable, blocks: Iterable) -> Iterator: ...


class LocalExecutor:
    """Runs blocks in this process, `workers` at a time on threads (default: two, or one on
    a one-CPU machine; 1: one after another).

    A block's compiled fits release Python's lock while they run, and a MuJoCo task's
    episodes spend most of their time in `mj_step`, which releases it too; a block alone
    leaves a core idle much of the time (its evaluation is one Python loop, its fits' small
    matrices use one thread), so two blocks at a time keep two cores busy. More than two
    are not the default: each holds its fits and its episodes' environments (8 GB at once
    for two Walker2d blocks at N = 10^4). A block's result does not depend on what runs
    beside it: each block is the same program whichever thread runs it, environments are
    pooled per thread (`workers` threads serve all the blocks of one `map`, so each pool is
    made once), and the compiled-function caches they share cost at worst a second compile
    when two threads fill them at once. The first error in a block is raised once the
    blocks running beside it have finished (and been handed back); no new block starts
    after it, and later errors are dropped. Closing the iterator early stops new blocks
    from starting; the running ones finish on their (daemon) threads.
    """

    def __init__(self, workers: int | None = None):
        if workers is not None and (not isinstance(workers, int) or workers < 1):
            raise MixiocError(f"workers must be a positive integer, not {workers!r}")
        self.workers = workers or min(available_cpus(), 2)

    def map(self, function: Callable, blocks: Iterable) -> Iterator:
        blocks = list(blocks)
        if self.workers == 1 or len(blocks) < 2:
            for block in blocks:
                yield block, function(block)
            return
        waiting = queue.SimpleQueue()
        for block in blocks:
            waiting.put(block)
        finished: queue.SimpleQueue = queue.SimpleQueue()
        stop = threading.Event()  # set on the first error, or when the caller stops reading

        def work():  # one of `workers` threads: blocks until none is left or stop is set
            while not stop.is_set():
                try:
                    block = waiting.get_nowait()
                except queue.Empty:
                    break
                try:
                    finished.put((block, function(block), None))
                except BaseException as error:  # noqa: BLE001 - handed to the caller
                    stop.set()
                    finished.put((block, None, error))
            finished.put(None)  # this thread is done

        threads = min(self.workers, len(blocks))
        for _ in range(threads):
            # daemon: an interrupted sweep exits without waiting for its blocks
            threading.Thread(target=work, daemon=True, name="mixioc-block").start()
        failure, done = None, 0
        try:
            while done < threads:
                item = finished.get()
                if item is None:
                    done += 1
                    continue
                block, result, error = item
                if error is not None:
                    failure = failure or error
                    continue
                yield block, result  # a block beside a failed one still counts
        finally:
            stop.set()
        if failure is not None:
            raise failure


def describe_cells(cells: Sequence, most: int = 4) -> str:
    """A block's cells in a line: 'N = 40: iocfdmq 0.10 seed 0, bc 0.00 seed 1 (+3 more)'."""
    named = [f"{c.method} {c.fraction:.2f} seed {c.seed}" for c in cells[:most]]
    more = f" (+{len(cells) - most} more)" if len(cells) > most else ""
    return f"N = {cells[0].n_pairs}: " + ", ".join(named) + more


class BlockFailure(MixiocError):
    """Blocks that failed on every try; `failures` holds (cells, error text) per block. Every
    other block's results were handed back before it was raised."""

    def __init__(self, failures: list[tuple[Sequence, str]]):
        self.failures = failures
        lines = [f"{describe_cells(cells)}: {error}" for cells, error in failures]
        super().__init__(f"{len(failures)} block(s) failed, the other blocks' rows are kept; "
                         "run the same command again to retry them:\n  " + "\n  ".join(lines))


_CACHE_SETTINGS = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")


def _run_remote(function: Callable, block, cache: dict):
    """A block on a Ray worker, with the driver's persistent compilation cache settings."""
    import jax

    for name, value in cache.items():
        if getattr(jax.config, name) != value:
            jax.config.update(name, value)
    return function(block)


def _blas_threads() -> dict:
    """The driver's BLAS thread settings, for the workers: Ray sets a worker's
    OMP_NUM_THREADS to its task's CPUs, and LAPACK's solves (the kernel baseline's) round
    differently with another thread count, which would make a table depend on where its
    blocks ran. Each variable as the driver has it; unset ones as OpenBLAS reads them then
    (this machine's CPUs)."""
    default = os.environ.get("OMP_NUM_THREADS") or str(available_cpus())
    return {"OMP_NUM_THREADS": default,
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS") or default}


def _ray():
    try:
        import ray
    except ImportError:
        raise MixiocError("the Ray executor needs Ray: pip install -e '.[ray]' (or "
                          "pip install 'ray>=2.40')") from None
    return ray


def _host_port(address: str | None) -> tuple[str, int] | None:
    """A HOST:PORT address as its parts; None for no address, auto or a URL (ray://...)."""
    if address is None or address == "auto" or "://" in address:
        return None
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise MixiocError(f"--address: expected auto, HOST:PORT or ray://HOST:PORT, got "
                          f"{address!r}")
    return host, int(port)


def _reachable(address: str | None, timeout: float = 5.0) -> None:
    """Refuse a HOST:PORT that nothing listens on at once (ray.init would retry for
    minutes)."""
    parts = _host_port(address)
    if parts is None:
        return
    host, port = parts
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as error:
        raise MixiocError(f"no Ray cluster answers at {address} ({error}); start one with "
                          "`ray start --head` or leave --address out for a local one") from None


def _first_line(error: BaseException) -> str:
    """A Ray error's cause in one line: the block's own exception where it raised one."""
    cause = getattr(error, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}".splitlines()[0]
    lines = [line for line in str(error).splitlines() if line.strip()]
    return f"{type(error).__name__}: {lines[0] if lines else ''}"


class RayExecutor:
    """Runs blocks as Ray tasks, at most `workers` at a time, handing each result back as it
    finishes.

    `address` is a running cluster's ("auto", or "HOST:PORT" of its head); without one a local
    cluster of `workers` CPUs (default: this machine's) is started for the run and stopped
    after it. Use the executor in a `with` block to keep one connection (or local cluster)
    for several `map` calls. Each block asks for `cpus_per_block` CPUs. A worker that dies
    holding a block is replaced and the block run again, up to `retries` times; a block that
    raises is not retried (the engine's functions are deterministic, so it would raise
    again). Failed blocks are reported together (`BlockFailure`) once every other block is
    in. Workers get the driver's JAX compilation cache settings, so workers that share its
    disk share its cache, and its BLAS thread count, so a block's figures are the same as
    the driver's would be on the same machine.
    """

    def __init__(self, address: str | None = None, workers: int | None = None,
                 retries: int = 3, cpus_per_block: float = 1.0):
        if workers is not None and (not isinstance(workers, int) or workers < 1):
            raise MixiocError(f"workers must be a positive integer, not {workers!r}")
        if not isinstance(retries, int) or retries < 0:
            raise MixiocError(f"retries must be a non-negative integer, not {retries!r}")
        if not cpus_per_block > 0:
            raise MixiocError(f"cpus_per_block must be positive, not {cpus_per_block!r}")
        _host_port(address)  # a malformed address is refused here, not when the run starts
        self.address = address
        self.workers = workers
        self.retries = retries
        self.cpus_per_block = cpus_per_block
        self._session = None

    def __enter__(self) -> RayExecutor:
        session = self._connected()
        session.__enter__()
        self._session = session
        return self

    def __exit__(self, *exc) -> None:
        session, self._session = self._session, None
        session.__exit__(*exc)

    @contextlib.contextmanager
    def _connected(self):
        ray = _ray()
        if self._session is not None:
            yield ray  # within `with`: one connection for every map
            return
        if ray.is_initialized():  # a caller's own ray.init(): use it and leave it running
            parts = _host_port(self.address)
            current = ray.get_runtime_context().gcs_address
            if parts is not None and current.rpartition(":")[2] != str(parts[1]):
                raise MixiocError(f"Ray is already connected to {current}, not "
                                  f"{self.address}; leave --address out to use it")
            yield ray
            return
        _reachable(self.address)
        settings = {"include_dashboard": False, "logging_level": "WARNING"}
        if self.address is None:
            settings["num_cpus"] = self.workers or available_cpus()
        with warnings.catch_warnings():
            # Ray starts its processes with fork + exec at once, which JAX's warning about
            # fork in a threaded process does not apply to.
            warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
            try:
                # "local": always a fresh cluster, never one that `ray start` left running
                ray.init(address=self.address or "local", **settings)
            except (ConnectionError, RuntimeError, ValueError) as error:
                raise MixiocError(f"cannot reach a Ray cluster at {self.address}: "
                                  f"{error}".splitlines()[0]) from None
        try:
            yield ray
        finally:
            ray.shutdown()

    def map(self, function: Callable, blocks: Iterable) -> Iterator:
        blocks = list(blocks)
        if not blocks:
            return
        import jax

        cache = {name: getattr(jax.config, name) for name in _CACHE_SETTINGS}
        if cache["jax_compilation_cache_dir"] is None:
            cache = {}
        failures = []
        with self._connected() as ray:
            task = ray.remote(num_cpus=self.cpus_per_block, max_retries=self.retries,
                              retry_exceptions=False,
                              runtime_env={"env_vars": _blas_threads()})(_run_remote)
            width = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)
                                               // self.cpus_per_block))
            shared = ray.put(function)  # the config and the task's data: once per map
            waiting = list(enumerate(blocks))[::-1]
            running: dict = {}
            try:
                while waiting or running:
                    while waiting and len(running) < width:
                        index, block = waiting.pop()
                        running[task.remote(shared, block, cache)] = index
                    [done], _ = ray.wait(list(running), num_returns=1)
                    index = running.pop(done)
                    try:
                        result = ray.get(done)
                    except ray.exceptions.RayError as error:
                        failures.append((blocks[index], _first_line(error)))
                        continue
                    yield blocks[index], result
            finally:
                if running and ray.is_initialized():  # interrupted: stop what still runs
                    for ref in running:
                        ray.cancel(ref, force=True)
        if failures:
            raise BlockFailure(failures)
