"""The registry of methods, a plain dict: adding a method is one module here and one entry.

Every other part of mixioc reads what it needs of a method (its trainer, which pairs it uses,
its label and search grid) from its entry; none compares method names.
"""

from __future__ import annotations

from mixioc.core.errors import MixiocError
from mixioc.core.methods.base import Method, Trainer, product_grid
from mixioc.core.methods.bc import BC, BC_ALL, BC_TRAINER, BC_TUNED
from mixioc.core.methods.iocfdmq import IOCFDMQ, VALUE_TRAINER
from mixioc.core.methods.iocfod import IOCFOD, LABEL_BLIND
from mixioc.core.methods.kernel import IOCFOD_KERNEL, KERNEL_TRAINER, fit_kernel, kernel_design
from mixioc.core.methods.weighted import BC_LIKELIHOOD, DWBC, ISWBC

METHODS: dict[str, Method] = {
    method.name: method for method in (IOCFDMQ, IOCFOD, IOCFOD_KERNEL, LABEL_BLIND, BC,
                                        BC_TUNED, BC_ALL, DWBC, ISWBC, BC_LIKELIHOOD)
}
"""Name -> `Method`. Searches follow this order (a method after the one it builds on); tables
and figures list methods by name."""


def get_method(name) -> Method:
    """The registered method of that name (a `Method` is returned as it is); an unknown name
    is refused with the list of known ones."""
    if isinstance(name, Method):
        return name
    if name not in METHODS:
        raise MixiocError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
    return METHODS[name]


__all__ = ["BC", "BC_ALL", "BC_LIKELIHOOD", "BC_TRAINER", "BC_TUNED", "DWBC", "IOCFDMQ",
           "IOCFOD", "IOCFOD_KERNEL", "ISWBC", "KERNEL_TRAINER", "LABEL_BLIND", "METHODS",
           "VALUE_TRAINER", "Method", "Trainer", "fit_kernel", "get_method", "kernel_design",
           "product_grid"]
