"""The README's example: IOCfDMQ on your own system (a cart with friction, 2 states, 1 control)."""

import jax.numpy as jnp
import numpy as np

import mixioc

system = mixioc.ControlAffineSystem(
    drift=lambda x: jnp.stack([x[1], -0.5 * x[1]]),           # F(x): position, velocity
    control_matrix=lambda x: jnp.array([[0.0], [1.0]]),         # G(x): force moves velocity
    control_cost=[[0.1]], tau=5.0, control_bounds=([-3.0], [3.0]), state_dim=2)

rng = np.random.default_rng(0)
states = rng.normal(size=(400, 2))
expert = np.clip(-(3.0 * states[:, :1] + 2.0 * states[:, 1:]), -3, 3)   # your demonstrations
bad = rng.random(400) < 0.1                                             # 10% plainly bad ones
controls = np.where(bad[:, None], -expert, expert)
demos = mixioc.Demonstrations(states=states, controls=controls, optimal=~bad)

model = mixioc.fit(system, demos, method="iocfdmq", seed=0)
test = rng.normal(size=(5, 2))
print("policy", model.policy(test).ravel())      # clip(R^-1 G^T grad V), eq. 5
print("value ", model.value(test))                # V(x)
print("reward", model.reward(test))               # q(x), eq. 6 (bounded form)
model.save("cart.npz")
same = mixioc.load("cart.npz", system=system)     # your own system: pass it back in
print("policy error on the optimal pairs:", mixioc.policy_error(same, demos))
