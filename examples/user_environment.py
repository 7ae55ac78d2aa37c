"""Your own gymnasium environment, from Python: record a careful and a clumsy demonstrator,
learn the dynamics from their transitions, fit IOCfDMQ, evaluate it in the environment.

The environment (defined here, unknown to mixioc) balances an unstable mass, x'' = 4 x + 2 u,
u in [-1, 1]; an episode ends once |x| > 1 and pays 1 - x^2 per step for up to 100 steps. The
same from the command line (with the policies in a file of yours):

    mixioc record Balance-v0 --policy mine.py:careful --episodes 8 --label optimal \\
        --noise 0.3 --out good.npz
    mixioc record Balance-v0 --policy mine.py:clumsy --episodes 8 --seed 100 \\
        --label suboptimal --out bad.npz
    mixioc fit good.npz bad.npz --env Balance-v0 --method iocfdmq --out model.npz
    mixioc evaluate model.npz --env Balance-v0
"""

import gymnasium
import numpy as np

import mixioc
from mixioc.tasks import get_task, record_episodes, run_episodes
from mixioc.tasks.gym import jax_policy


class Balance(gymnasium.Env):
    def __init__(self):
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.dt = 0.05

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.2, 0.2, size=2)
        return self.state.copy(), {}

    def step(self, action):
        u = float(np.clip(action[0], -1.0, 1.0))
        x, v = self.state
        v += self.dt * (4.0 * x + 2.0 * u)
        x += self.dt * v
        self.state = np.array([x, v])
        return self.state.copy(), 1.0 - x**2 - 0.01 * u**2, bool(abs(x) > 1.0), False, {}


gymnasium.register(id="Balance-v0", entry_point=Balance, max_episode_steps=100)


def careful(observations):  # a batch of observations (n, 2) in, controls (n, 1) out
    return np.clip(-(observations @ np.array([6.0, 2.5]))[:, None], -1.0, 1.0)


def clumsy(observations):
    return np.ones((len(observations), 1))


task = get_task("Balance-v0")  # any gymnasium id: nothing to register with mixioc
good = record_episodes(task.env_id, careful, episodes=8, noise=0.3)  # clean labels, noisy path
bad = record_episodes(task.env_id, clumsy, episodes=8, seed=100, optimal=False)
demos = mixioc.Demonstrations.concatenate([good, bad])
print(demos)

dynamics = mixioc.fit_dynamics(demos)  # F, G and a variance, from every transition
system = dynamics.as_system(task.control_cost, task.tau, task.control_bounds, dt=task.dt)
model = mixioc.fit(system, demos, method="iocfdmq", progress=True)
model.save("balance.npz")

policy = jax_policy(mixioc.load("balance.npz").policy_fn())  # the file holds the dynamics
returns = run_episodes(task.env_id, policy, range(20)).returns
print(f"IOCfDMQ: return {returns.mean():.1f} ± {returns.std():.1f} over 20 episodes "
      f"(the careful demonstrator {run_episodes(task.env_id, careful, range(20)).returns.mean():.1f}"
      f", the clumsy one {run_episodes(task.env_id, clumsy, range(20)).returns.mean():.1f})")
