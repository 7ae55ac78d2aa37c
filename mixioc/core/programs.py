"""Programs built once per process: the one keyed store behind every compiled train
function (a fit's, a stack of fits', the dynamic network's, the encoder's), so that repeated
fits with the same shapes and static settings reuse one compiled program."""

from __future__ import annotations

from collections.abc import Callable, Hashable

_PROGRAMS: dict = {}


def built_once(kind: str, key: Hashable, build: Callable):
    """`build()` the first time (kind, key) is asked for; the same object every time after.
    `kind` names the family ('fit', 'stack', 'dynamics', 'encoder'); `key` is everything the
    program is specialised on."""
    if (kind, key) not in _PROGRAMS:
        _PROGRAMS[kind, key] = build()
    return _PROGRAMS[kind, key]


def built(kind: str) -> int:
    """How many programs of a family this process has built (a test's view of sharing)."""
    return sum(1 for family, _ in _PROGRAMS if family == kind)
