"""What every sub-command shares: argument types, `--set NAME=VALUE`, tasks by name, and how
help is formatted."""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing

import numpy as np

from mixioc.core.config import FitConfig
from mixioc.core.errors import MixiocError
from mixioc.tasks import get_task


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the descriptions' line breaks and shows every default that is not None/False."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        shown = default is not None and default is not False and default != argparse.SUPPRESS
        if shown and "%(default)" not in text and action.option_strings:
            text += " (default: %(default)s)"
        return text


def checked(convert, accept, what: str):
    """An argparse type: `convert` the text, then refuse values `accept` rejects."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not accept(value):  # NaN fails every comparison, so is refused
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


positive_int = checked(int, lambda value: value >= 1, "a positive integer")
fraction = checked(float, lambda value: 0.0 <= value <= 1.0, "a number in [0, 1]")
seed = checked(int, lambda value: value >= 0, "a non-negative integer")
non_negative = checked(float, lambda value: value >= 0.0, "a non-negative number")


def list_of(item_type, what: str):
    """An argparse type for a comma-separated, non-empty list such as `25,50,100`."""

    def parse(text: str) -> tuple:
        items = [part.strip() for part in text.split(",") if part.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {what}")
        try:
            return tuple(item_type(part) for part in items)
        except (argparse.ArgumentTypeError, ValueError):
            raise argparse.ArgumentTypeError(
                f"expected a comma-separated list of {what}, got {text!r}") from None

    return parse


def seed_list(text: str) -> tuple[int, ...]:
    """An argparse type for seeds: `0,1,2`, a range `0-9` (both ends included), or both."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        first, dash, last = part.partition("-")
        try:
            low, high = int(first), int(last if dash else first)
        except ValueError:
            low, high = -1, -2
        if not part or low < 0 or high < low:
            raise argparse.ArgumentTypeError(f"expected seeds such as 0,1,2 or 0-9, got "
                                             f"{text!r}")
        seeds.extend(range(low, high + 1))
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"seeds repeat in {text!r}")
    return tuple(seeds)


def joined(values) -> str:
    return ",".join(str(v) for v in values)


# --- `--set name=value` ------------------------------------------------------------------------

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


def _parse_value(name: str, field_type, text: str):
    """`text` as a value of `field_type` (float, int, bool, or a tuple of ints or strs)."""
    try:
        if field_type is bool:
            if text.lower() in _TRUE | _FALSE:
                return text.lower() in _TRUE
            raise ValueError
        if field_type in (int, float):
            return field_type(text)
        if typing.get_origin(field_type) is tuple:
            item_type = typing.get_args(field_type)[0]
            return tuple(item_type(part.strip()) for part in text.split(",") if part.strip())
        if typing.get_origin(field_type) in (typing.Union, types.UnionType):  # e.g. int | None
            options = [t for t in typing.get_args(field_type) if t is not type(None)]
            if text.lower() == "none" and len(options) < len(typing.get_args(field_type)):
                return None
            if len(options) == 1:
                return _parse_value(name, options[0], text)
    except ValueError:
        kind = getattr(field_type, "__name__", str(field_type))
        raise MixiocError(f"--set {name}={text}: expected a value of type {kind}") from None
    raise MixiocError(f"--set cannot parse values of {name} ({field_type})")


def parse_settings(assignments: list[str] | None, settings_type=FitConfig,
                   option: str = "--set") -> dict:
    """`["max_steps=200", "hidden=32,32"]` -> `{"max_steps": 200, "hidden": (32, 32)}`, each
    value parsed by the type of the field of that name of `settings_type` (a dataclass:
    `FitConfig` for --set, `EncoderConfig` for --encoder-set)."""
    types = typing.get_type_hints(settings_type)
    fields = [f.name for f in dataclasses.fields(settings_type)]
    settings = {}
    for assignment in assignments or []:
        name, equals, text = assignment.partition("=")
        name = name.strip()
        if not equals:
            raise MixiocError(f"{option} expects NAME=VALUE, got {assignment!r}")
        if name not in fields:
            what = "fit setting" if settings_type is FitConfig else "setting"
            raise MixiocError(f"unknown {what} {name!r} in {option}; choose from "
                              f"{', '.join(fields)}")
        settings[name] = _parse_value(name, types[name], text.strip())
    return settings


def control_cost(text: str | None, control_dim: int, default) -> np.ndarray:
    """`--control-cost`: one number s (R = s I) or d_u numbers (R diagonal); else `default`."""
    if text is None:
        return np.asarray(default, np.float64)
    try:
        values = np.array([float(part) for part in text.split(",") if part.strip()])
    except ValueError:
        raise MixiocError(f"--control-cost expects a number or {control_dim} comma-separated "
                          f"numbers, got {text!r}") from None
    if values.size == 1:
        values = np.full(control_dim, values[0])
    if values.size != control_dim or not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise MixiocError(f"--control-cost needs one positive number or {control_dim} of them "
                          f"(the diagonal of R), got {text!r}")
    return np.diag(values)


def task_of(name: str, unbounded: bool = False, mode: str | None = None):
    """The task a command names: a registered task or any gymnasium id, with the pendulum's
    --unbounded and --mode applied (and refused for other tasks)."""
    task = get_task(name)
    if unbounded:
        if not hasattr(task, "bounded"):
            raise MixiocError(f"--unbounded: for the pendulum tasks only, not {task.name}")
        task = dataclasses.replace(task, bounded=False)
    if mode not in (None, "rollout"):
        if not hasattr(task, "mode"):
            raise MixiocError(f"--mode: for the pendulum only, not {task.name}")
        task = dataclasses.replace(task, mode=mode)
    return task
