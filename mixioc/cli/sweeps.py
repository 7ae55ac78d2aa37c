"""What the commands that run sweeps (`reproduce`, `search`) share: where their blocks run.

Kept apart from `mixioc.cli.common`, which every command imports, so that `cli/fit.py`'s
imports never reach the sweep engine's executors."""

from __future__ import annotations

import contextlib

from mixioc.cli.common import positive_int
from mixioc.core.errors import MixiocError
from mixioc.experiments.executors import LocalExecutor, RayExecutor


def add_executor_arguments(parser) -> None:
    """--executor, --address and --workers: where a sweep's or a search's blocks run."""
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="run the blocks in this process, or as Ray tasks (needs "
                             "pip install -e '.[ray]')")
    parser.add_argument("--address", metavar="auto|HOST:PORT",
                        help="with --executor ray: a running cluster's head (`ray start "
                             "--head` prints it; auto finds one on this machine); without it "
                             "a local cluster is started and stopped for the run")
    parser.add_argument("--workers", type=positive_int, metavar="K",
                        help="at most K blocks at a time (default: two on this machine, "
                             "one per CPU of a Ray cluster); the table is the same for any K")


def executor_of(args):
    """The executor that --executor, --address and --workers name, as a context manager."""
    if args.executor == "local":
        if args.address is not None:
            raise MixiocError("--address is for --executor ray")
        return contextlib.nullcontext(LocalExecutor(args.workers))
    return RayExecutor(address=args.address, workers=args.workers)
