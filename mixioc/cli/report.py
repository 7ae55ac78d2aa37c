"""`mixioc report`: the results pages, generated from the committed run folders."""

from __future__ import annotations

import argparse
import contextlib
import io
import shlex
from pathlib import Path

from mixioc.cli.common import HelpFormatter
from mixioc.core.errors import MixiocError
from mixioc.experiments.claims import DOCUMENTS, fill_document
from mixioc.experiments.pages import DATA, FIGURES, TEMPLATE, Runs, build_pages


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "report", formatter_class=HelpFormatter, help="rebuild the results pages from data",
        description="Rebuild every results page from the run folders it cites: each folder\n"
                    f"DATA/PAGE/ with a template {TEMPLATE} becomes PAGES/PAGE.md, every\n"
                    "table recomputed from the runs' per-seed rows and every figure redrawn\n"
                    "(`mixioc.experiments.pages`), and every generated region of the\n"
                    "documents (the claims, the README's headline table;\n"
                    "`mixioc.experiments.claims`). --check writes nothing and exits 1 when a\n"
                    "page or a document is not what its data give.")
    parser.add_argument("--data", metavar="DIR", default=str(DATA),
                        help="the pages' data folders (default: %(default)s)")
    parser.add_argument("--pages", metavar="DIR", default="docs/results",
                        help="where the pages go (default: %(default)s)")
    parser.add_argument("--figures", metavar="DIR", default=str(FIGURES),
                        help="where the figures go (default: %(default)s)")
    parser.add_argument("--documents", metavar="FILE", nargs="*",
                        default=[str(p) for p in DOCUMENTS],
                        help="documents whose generated regions ('<!-- generated NAME -->') "
                             "are rebuilt from DATA/NAME.json (default: %(default)s)")
    parser.add_argument("--check", action="store_true",
                        help="compare the pages with what the data give; write nothing")
    parser.set_defaults(run=run)


def config_of_command(command: str):
    """The sweep configuration that a recorded `mixioc reproduce ...` command runs on this
    code (the command as typed, with or without the path to `mixioc` before it). It is
    parsed by `mixioc reproduce`'s own parser, not the whole command line's (`build_parser`),
    which imports this module: no import circle."""
    from mixioc.cli import reproduce

    argv = shlex.split(command)
    if "reproduce" not in argv:
        raise MixiocError(f"a run folder's command must be a `mixioc reproduce`, not {command!r}")
    said = io.StringIO()
    try:
        with contextlib.redirect_stderr(said):  # argparse's usage text: one line is enough
            parser = argparse.ArgumentParser(prog="mixioc")
            reproduce.add_parser(parser.add_subparsers(dest="command", required=True))
            args = parser.parse_args(argv[argv.index("reproduce"):])
    except SystemExit:
        why = said.getvalue().strip().splitlines()[-1:] or ["?"]
        raise MixiocError(f"the recorded command {command!r} does not parse ({why[0]})"
                          ) from None
    return reproduce.config_of(args)


def run(args) -> int:
    data = Path(args.data)
    if not data.is_dir():
        raise MixiocError(f"{data} is not a folder")
    runs = Runs(data, config_of_command)  # each run folder read once for pages and documents
    pages = build_pages(data, Path(args.pages), config_of_command, Path(args.figures),
                        check=args.check, runs=runs)
    for document in map(Path, args.documents):
        if not document.is_file():
            raise MixiocError(f"{document} does not exist (run from the repository root, or "
                              "name the documents with --documents)")
        if fill_document(document, data, config_of_command, check=args.check, runs=runs):
            pages.append(document)
    if args.check:
        for page in pages:
            print(f"{page}: not what its data give; run `mixioc report`")
        return 1 if pages else 0
    for page in pages:
        print(page)
    return 0
