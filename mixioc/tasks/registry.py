"""The registry of tasks, in one place: every task the project ships, by name, and
`get_task`, which also builds a plain `GymTask` of any other gymnasium environment id.

The tasks' modules never import this one (nor each other in a circle): the pendulum
(`pendulum`, `observations`) and the MuJoCo tasks (`mujoco`, which builds its coverage and
user-mix variants) each define their tasks; this module lists them.
"""

from __future__ import annotations

import logging

from mixioc.tasks.base import Task
from mixioc.tasks.episodes import check_environment
from mixioc.tasks.gym import GymTask
from mixioc.tasks.mujoco import MUJOCO_TASKS
from mixioc.tasks.observations import PENDULUM_PIXELS, PENDULUM_RANGE
from mixioc.tasks.pendulum import PENDULUM, PENDULUM_LEARNED, PENDULUM_UNBOUNDED

LOG = logging.getLogger("mixioc.tasks")

TASKS: dict[str, Task] = {task.name: task for task in (
    PENDULUM, PENDULUM_UNBOUNDED, PENDULUM_LEARNED, PENDULUM_PIXELS, PENDULUM_RANGE,
    *MUJOCO_TASKS.values())}
"""Registered tasks by name: the pendulum (bounded, unbounded, with learned dynamics, through
a camera and range sensors) and the MuJoCo tasks (the paper's, the model-free ladder's, their
coverage and user-mix protocols). Register your own by adding an entry; any gymnasium id
works without one (see `get_task`)."""


def plain_task_note(env_id: str) -> str:
    """What `get_task` says when it builds a plain `GymTask`: no registered task of that name,
    and which registered tasks run the same environment (they carry an expert, a protocol and
    recorded choices that the plain one does not)."""
    same = [name for name, task in TASKS.items()
            if isinstance(task, GymTask) and task.env_id == env_id]
    also = f" (the registered {', '.join(same)} run{'s' if len(same) == 1 else ''} it too)"
    return (f"{env_id} is no registered task: the environment as gymnasium makes it, with no "
            f"expert and the identity control cost{also if same else ''}")


def get_task(name: str | Task) -> Task:
    """The registered task of that name, or, for any other gymnasium environment id (also
    'module:Env-v0', which imports the module that registers it), a plain `GymTask` of it,
    which it says (`plain_task_note`, logged at INFO on the 'mixioc.tasks' logger)."""
    if isinstance(name, Task):
        return name
    if name in TASKS:
        return TASKS[name]
    check_environment(name, known=sorted(TASKS))
    LOG.info(plain_task_note(name))
    return GymTask(env_id=name)
