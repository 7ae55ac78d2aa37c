"""Tasks: what an experiment runs on. `Task` is the interface; the registry `TASKS` holds the
paper's (the pendulum, bounded and unbounded, and MuJoCo Hopper and Walker2d), the pendulum
seen through a camera or range sensors (`pendulum-pixels`, `pendulum-range`), the model-free
ladder's (InvertedPendulum-v5, InvertedDoublePendulum-v5), in one place
(`mixioc.tasks.registry`); any other gymnasium environment id works through `get_task`
without registering anything."""

from mixioc.tasks.base import SPLITS, Task
from mixioc.tasks.episodes import record_episodes, run_episodes
from mixioc.tasks.gym import GymTask
from mixioc.tasks.mujoco import HOPPER, WALKER2D
from mixioc.tasks.observations import PENDULUM_PIXELS, PENDULUM_RANGE, ObservedPendulumTask
from mixioc.tasks.pendulum import PENDULUM, PENDULUM_LEARNED, PENDULUM_UNBOUNDED, PendulumTask
from mixioc.tasks.registry import TASKS, get_task

__all__ = ["HOPPER", "PENDULUM", "PENDULUM_LEARNED", "PENDULUM_PIXELS", "PENDULUM_RANGE",
           "PENDULUM_UNBOUNDED", "SPLITS", "TASKS", "WALKER2D", "GymTask", "ObservedPendulumTask",
           "PendulumTask", "Task", "get_task", "record_episodes", "run_episodes"]
