"""Policies for `mixioc record --policy benchmarks/probes/policies.py:NAME` (user_mix_cli.sh):
the shipped experts and a uniformly random policy, as a user would write them."""

import numpy as np

from mixioc.tasks.actors import load_expert
from mixioc.tasks.episodes import jax_policy

_EXPERTS: dict = {}
_RANDOM = np.random.default_rng(0)


def _expert(name: str):
    if name not in _EXPERTS:
        _EXPERTS[name] = jax_policy(load_expert(name)[0])
    return _EXPERTS[name]


def hopper(states):
    return _expert("hopper")(states)


def walker2d(states):
    return _expert("walker2d")(states)


def random3(states):
    return _RANDOM.uniform(-1.0, 1.0, size=(len(states), 3))


def random6(states):
    return _RANDOM.uniform(-1.0, 1.0, size=(len(states), 6))
