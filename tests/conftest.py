import os
import shutil
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest

import mixioc

# One persistent compilation cache for the whole run: both pytest-xdist workers and every
# process a test starts (the environment variable, which JAX and `mixioc` read) compile a
# program once, where each would compile the same tiny fits again. A test that checks the
# cache's own setting sets and restores it.
# The first process (pytest itself, whose environment the workers inherit) makes it and
# removes it when the run ends.
_OWN = "JAX_COMPILATION_CACHE_DIR" not in os.environ
_COMPILED = Path(tempfile.gettempdir()) / f"mixioc-tests-jax-{os.getpid()}"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_COMPILED))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# A size limit turns on JAX's file lock, so that no process reads an entry another is still
# writing (a warning, which this suite makes an error).
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(2**34))
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
jax.config.update("jax_compilation_cache_max_size",
                  int(os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"]))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def pytest_sessionstart(session):
    # A run that was killed left its cache behind: remove those whose process is gone.
    if _OWN:
        for stale in _COMPILED.parent.glob("mixioc-tests-jax-*"):
            pid = stale.name.rsplit("-", 1)[-1]
            if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
                shutil.rmtree(stale, ignore_errors=True)


def pytest_sessionfinish(session, exitstatus):
    if _OWN:
        shutil.rmtree(_COMPILED, ignore_errors=True)


@pytest.fixture(scope="session")
def lq_problem():
    """A 3-state, 2-control linear-quadratic problem and its Riccati solution."""
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-0.5, -1.0, -0.3]])
    b = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    q = np.eye(3)
    r = np.diag([0.5, 1.0])
    tau = 5.0
    p, gain = mixioc.discounted_lqr(a, b, q, r, tau)
    system = mixioc.linear_system(a, b, r, tau, name=None)
    return {"a": a, "b": b, "q": q, "r": r, "tau": tau, "P": p, "K": gain, "system": system}


@pytest.fixture(scope="session")
def lq_demos(lq_problem):
    rng = np.random.default_rng(0)
    states = rng.normal(size=(600, 3))
    controls = -states @ lq_problem["K"].T
    return mixioc.Demonstrations(states, controls, np.ones(600, dtype=bool))
