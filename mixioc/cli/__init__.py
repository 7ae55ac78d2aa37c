"""The `mixioc` command: a thin shell over the Python API, one small parser per sub-command.

    mixioc demos pendulum --pairs 100 --suboptimal-fraction 0.1 --seed 0 --out demos.npz
    mixioc record Pendulum-v1 --policy mine.py:policy --episodes 20 --label optimal --out a.npz
    mixioc fit demos.npz --system pendulum --method iocfdmq --out model.npz
    mixioc fit a.npz b.npz --env Pendulum-v1 --method iocfdmq --out model.npz
    mixioc evaluate model.npz [--env ENV_ID]
    mixioc plot model.npz
    mixioc reproduce pendulum --quick
    mixioc search pendulum --out choices.json
    mixioc report

Every sub-command calls functions a user can call from Python (`mixioc.fit`, `mixioc.load`,
`mixioc.experiments.sweep.run_sweep`, ...), with the settings the sweeps use, so a number
printed here is the number the sweep would give. Bad input (`mixioc.MixiocError`) prints one
line `mixioc: error: ...` and exits with status 2; nothing is written unless a command
succeeds (files are written atomically).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

import jax

from mixioc.cli import (
    compare,
    demos,
    evaluate,
    fit,
    plot,
    record,
    report,
    reproduce,
    search,
    train_expert,
)
from mixioc.cli.common import HelpFormatter, parse_settings
from mixioc.core.errors import MixiocError
from mixioc.core.io import default_cache_dir

COMMANDS = {"demos": demos, "record": record, "fit": fit, "evaluate": evaluate, "plot": plot,
            "reproduce": reproduce, "compare": compare, "search": search,
            "report": report, "train-expert": train_expert}
"""Sub-command -> its module, each with `add_parser(commands)` and `run(args)`."""

NO_JAX_CACHE = "MIXIOC_NO_JAX_CACHE"
"""Environment variable; when set, JAX's persistent compilation cache is left off."""

__all__ = ["COMMANDS", "NO_JAX_CACHE", "build_parser", "enable_compilation_cache", "main",
           "parse_settings"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mixioc", formatter_class=HelpFormatter,
        description="Inverse optimal control from demonstrations of mixed quality (IOCfDMQ).\n"
                    "Record or make demonstrations, fit, evaluate and plot models, and run the\n"
                    "paper's experiments.",
        epilog="Compiled programs are cached in $MIXIOC_CACHE/jax (default ~/.cache/mixioc/jax);\n"
               f"set {NO_JAX_CACHE}=1 to turn that off.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS.values():
        module.add_parser(commands)
    return parser


def enable_compilation_cache() -> None:
    """JAX's persistent compilation cache in <default_cache_dir()>/jax, so a second run of a
    command skips most compilation; off when $MIXIOC_NO_JAX_CACHE is set, and left where
    $JAX_COMPILATION_CACHE_DIR puts it when that is set."""
    if os.environ.get(NO_JAX_CACHE) or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    jax.config.update("jax_compilation_cache_dir", str(default_cache_dir() / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


class _Notes(logging.Handler):
    """The library's notes (INFO on the 'mixioc' loggers: a plain task built for an
    environment id, for one), kept while a command runs: printed one line each on standard
    error after it succeeds, dropped when it fails, so that bad input still reads as one
    line."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.kept: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.getMessage() not in self.kept:
            self.kept.append(record.getMessage())

    def flush_to_stderr(self, print_them: bool) -> None:
        for line in self.kept if print_them else ():
            print(f"mixioc: note: {line}", file=sys.stderr)
        self.kept = []


_NOTES = _Notes()


def _keep_notes() -> int:
    """Collect the library's notes while a command runs (one handler, however often main
    runs in one process); returns the 'mixioc' logger's level before, which `main` puts
    back when the command ends."""
    logger = logging.getLogger("mixioc")
    before = logger.level
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    if _NOTES not in logger.handlers:
        logger.addHandler(_NOTES)
    _NOTES.kept = []
    return before


def main(argv: list[str] | None = None) -> int:
    """Run the command line `argv` (default `sys.argv[1:]`); returns the exit status."""
    level = _keep_notes()
    try:
        return _run(argv)
    finally:
        logging.getLogger("mixioc").setLevel(level)


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help (0) or a usage error (2)
        return stop.code if isinstance(stop.code, int) else 2
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what a run records of itself
    try:
        enable_compilation_cache()
        status = args.run(args)
        _NOTES.flush_to_stderr(status == 0)
        return status
    except (MixiocError, OSError) as error:  # OSError: an unwritable --out, for one
        _NOTES.flush_to_stderr(False)
        print(f"mixioc: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if getattr(args, "resumable", False):
            print("mixioc: interrupted; run the same command again to resume from the finished "
                  "cells", file=sys.stderr)
        else:
            print("mixioc: interrupted; nothing was written; run the same command again to "
                  "resume", file=sys.stderr)
        return 130
