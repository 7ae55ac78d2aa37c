"""`mixioc plot MODEL`: a fitted model's training curve and, for a 2-D state, its value and
policy over the state box."""

from __future__ import annotations

from pathlib import Path

from mixioc.cli.common import HelpFormatter
from mixioc.core.model import load


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "plot", formatter_class=HelpFormatter, help="plot a model's training and its V",
        description="Draw a saved model's training curve (the loss and its parts per chunk of\n"
                    "steps) and, for a 2-D state, V and the policy over the box its training\n"
                    "states span.")
    parser.add_argument("model", metavar="MODEL", help="model file written by `mixioc fit`")
    parser.add_argument("--out", metavar="PNG", help="image to write (default: MODEL.png)")
    parser.set_defaults(run=run)


def run(args) -> int:
    from mixioc.experiments.plots import plot_model  # matplotlib only when plotting

    model = load(args.model)
    out = Path(args.out) if args.out else Path(args.model).with_suffix(".png")
    plot_model(model, out)
    print(f"wrote {out}")
    return 0
