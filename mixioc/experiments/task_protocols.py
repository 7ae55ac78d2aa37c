"""Each kind of task's experiment protocol: the default sweep, the search, the ablations, the
file names of a sweep's outputs and the key of its recorded choices.

A `Task` describes the environment (its spaces, its system or nominal one, its
demonstrations and pools, evaluation, the expert, held-out pairs); how experiments sweep it
lives here, dispatched on the task's class (`functools.singledispatch`, so a subclass takes
its parent's unless it registers its own). A new kind of task registers its protocol
beside its class, for example::

    @sweep_protocol.register
    def _(task: MyTask, quick: bool = False) -> dict:
        return dict(n_pairs=(100, 1000), seeds=(0, 1, 2))

The protocols' numbers are the recorded sweeps' own: a change here changes what
`mixioc reproduce` runs (and a sweep folder's digest refuses to resume across it).
"""

from __future__ import annotations

import functools

from mixioc.tasks.base import Task
from mixioc.tasks.field import SHARES, FieldTask
from mixioc.tasks.gym import GymTask
from mixioc.tasks.mixes import MixedTask
from mixioc.tasks.observations import ObservedPendulumTask
from mixioc.tasks.pendulum import STATE_BOX, PendulumTask

JOINT_ABLATION = {"joint": (("iocfdmq", "iocfod"), {"joint_dynamics": True,
                                                    "dynamics_weight": 0.1})}
"""V and the dynamic network fitted together, in the task's own policy form."""


# --- the default sweep -----------------------------------------------------------------------

@functools.singledispatch
def sweep_protocol(task: Task, quick: bool = False) -> dict:
    """The task's default sweep, as `mixioc.experiments.config.SweepConfig` fields (and
    "settings", "task" and "fit" entries, which `protocols.default_config` reads); none for
    a kind of task that registers none."""
    return {}


@sweep_protocol.register
def _(task: PendulumTask, quick: bool = False) -> dict:
    """Fig. 1: N = 25 ... 1600, 5 seeds, the paper's three mixes, every method, 100 test
    episodes; quick: N = 50, 200, 400, the 90/10 mix, two seeds, 50 episodes."""
    panels = (("the paper's comparison", ("iocfdmq", "iocfod", "iocfod-kernel")),
              ("ignoring labels or the model", ("iocfod", "label-blind", "bc")))
    full = dict(n_pairs=(25, 50, 100, 200, 400, 800, 1600), seeds=(0, 1, 2, 3, 4),
                suboptimal_fractions=(0.05, 0.1, 0.3),
                methods=("iocfdmq", "iocfod", "iocfod-kernel", "label-blind", "bc"),
                episodes=100, panels=panels)
    if task.learned_dynamics:
        # IOCfOD-kernel and label-blind answer questions of the known model (Fig. 1);
        # the rung adds the dynamics' error on held-out pairs, per training mix.
        full.update(methods=("iocfdmq", "iocfod", "bc"), panels=(),
                    dynamics_fractions=(0.0, 0.1, 0.3))
    if quick:
        full.update(n_pairs=(50, 200, 400), seeds=(0, 1), episodes=50,
                    suboptimal_fractions=(0.1,))
        if task.learned_dynamics:
            full.update(dynamics_fractions=(0.0, 0.1))
    return full


@sweep_protocol.register
def _(task: ObservedPendulumTask, quick: bool = False) -> dict:
    """`pendulum-learned`'s, without the dynamics table (its errors would be in each fit's
    own latent coordinates, which do not compare)."""
    return {**sweep_protocol.dispatch(PendulumTask)(task, quick), "dynamics_fractions": ()}


@sweep_protocol.register
def _(task: GymTask, quick: bool = False) -> dict:
    """Fig. 2: the paper's N = 40 ... 120 (dynamics error and returns) and N up to 10^4
    (returns), 0-50% sub-optimal, 5 seeds, 100 test episodes, mini-batches of 512; quick:
    N = 40, 120 and 1000, two mixes, two seeds, 10 episodes, smaller pools. The task's
    `sweep` changes the full protocol."""
    full = dict(n_pairs=(40, 60, 80, 100, 120), extended_pairs=(300, 1000, 3000, 10000),
                dynamics_fractions=(0.0, 0.1, 0.3, 0.5),
                suboptimal_fractions=(0.05, 0.1, 0.3, 0.5), seeds=(0, 1, 2, 3, 4),
                episodes=100, methods=("iocfdmq", "iocfod", "bc"),
                fit=(("batch_size", 512),))
    full.update(dict(task.sweep))
    if quick:
        full.update(n_pairs=(40, 120), extended_pairs=(1000,), dynamics_fractions=(0.0, 0.3),
                    suboptimal_fractions=(0.1, 0.3), seeds=(0, 1), episodes=10,
                    task=(("expert_episodes", max(4, task.expert_episodes // 3)),
                          ("fall_episodes", 500)))
    return full


@sweep_protocol.register
def _(task: MixedTask, quick: bool = False) -> dict:
    """N = 300, 1000 and 3000 optimal pairs (about one, three and ten of Hopper's noisy
    episodes), 5-50% sub-optimal, 10 seeds, 50 test episodes, every value method at every
    share on one draw, the library's defaults with mini-batches of 512; quick: N = 300
    and 1000, two mixes, two seeds, 10 episodes."""
    full = dict(n_pairs=(300, 1000, 3000), suboptimal_fractions=(0.05, 0.1, 0.3, 0.5),
                dynamics_fractions=(0.0, 0.05, 0.1, 0.3, 0.5), seeds=tuple(range(10)),
                episodes=50, methods=("iocfdmq", "iocfod", "bc", "bc-tuned"),
                shared_draws=True, settings="library", fit=(("batch_size", 512),),
                comparisons=(("iocfdmq", "iocfod"), ("iocfdmq", "bc"),
                             ("iocfdmq", "bc-tuned"), ("iocfod", "iocfod")))
    full.update(dict(task.sweep))
    if quick:
        full.update(n_pairs=(300, 1000), suboptimal_fractions=(0.1, 0.5),
                    dynamics_fractions=(0.0, 0.1, 0.5), seeds=(0, 1), episodes=10)
    return full


FIELD_METHODS = ("iocfdmq", "iocfod", "dwbc", "iswbc", "bc-tuned", "bc-all")
"""The field's protocols' methods: the paper's two, the two peers, the tuned BC on the
labelled episodes and BC on every pair."""


@sweep_protocol.register
def _(task: FieldTask, quick: bool = False) -> dict:
    """K = 1, 3 and 10 labelled expert episodes, the protocol's share (`field.SHARES`), 10
    seeds, 50 test episodes, every method on one draw per seed, the library's defaults with
    mini-batches of 512, IOCfDMQ paired against each, and the dynamics table of the draw's
    dynamic networks (their error and G's, as the fits learned them); quick: K = 1 and 3,
    two seeds, 10 episodes, pools for K = 3."""
    share = SHARES[task.kind]
    full = dict(n_pairs=(1, 3, 10), suboptimal_fractions=(share,), dynamics_fractions=(share,),
                seeds=tuple(range(10)), episodes=50, methods=FIELD_METHODS, one_draw=True,
                axis="K", settings="library", fit=(("batch_size", 512),),
                comparisons=tuple(("iocfdmq", m) for m in FIELD_METHODS[1:]))
    full.update(dict(task.sweep))
    if quick:
        full.update(n_pairs=(1, 3), seeds=(0, 1), episodes=10,
                    task=(("expert_episodes", 3 * (1 + task.ratio)),
                          ("fall_episodes", 6 * task.ratio)))
    return full


# --- the search ------------------------------------------------------------------------------

@functools.singledispatch
def search_protocol(task: Task) -> dict:
    """The task's default search, as `mixioc.experiments.config.SearchConfig` fields."""
    return {}


@search_protocol.register
def _(task: PendulumTask) -> dict:
    """Demonstration seeds 1000 and 1001, N = 50, 200, 800, 50 validation episodes, every
    mix of the sweep."""
    return dict(n_pairs=(50, 200, 800), seeds=(1000, 1001), episodes=50, fractions=None)


@search_protocol.register
def _(task: GymTask) -> dict:
    """Demonstration seeds 1000 and 1001, N = 120 and 1000, 10 validation episodes, the
    mixed methods at 10% sub-optimal."""
    return dict(n_pairs=(120, 1000), seeds=(1000, 1001), episodes=10, fractions=(0.1,))


@search_protocol.register
def _(task: MixedTask) -> dict:
    """Demonstration seeds 1000 and 1001, N = 300 and 1000, 10 validation episodes, the
    mixed methods at 30% sub-optimal."""
    return dict(n_pairs=(300, 1000), seeds=(1000, 1001), episodes=10, fractions=(0.3,))


@search_protocol.register
def _(task: FieldTask) -> dict:
    """Demonstration seeds 1000 and 1001, K = 1 and 3, 10 validation episodes, the sweep's
    share."""
    return dict(n_pairs=(1, 3), seeds=(1000, 1001), episodes=10, fractions=None)


# --- the ablations ---------------------------------------------------------------------------

@functools.singledispatch
def ablations(task: Task) -> dict[str, tuple]:
    """Named variants: name -> (the methods rerun, the FitConfig settings changed), or
    (methods, settings, the ablation whose recorded choices it starts from)."""
    return {}


@ablations.register
def _(task: PendulumTask) -> dict:
    """IOCfDMQ with parts switched off, to tell which part of it the sub-optimal pairs
    help through (the hinge L-, their states in B, their states in the input
    normalisation), the paper's unsaturated loss instead of the clipped-policy one,
    both methods normalised by the known state box instead of their data (does IOCfOD gain
    what the sub-optimal states give the normaliser without any sub-optimal pair?), and,
    with bounded torque, both with the squashed policy and its matching loss; with F and
    G learned, both with V and the dynamic network fitted together (`joint`, the NLL's
    weight 0.1 as on the gymnasium tasks; `mixioc.core.joint`)."""
    return {
        "no-hinge": (("iocfdmq",), {"lambda_minus": 0.0}),
        "no-hinge-optimal-regulariser": (("iocfdmq",), {"lambda_minus": 0.0,
                                                        "suboptimal_in_regulariser": False}),
        "no-hinge-optimal-normaliser": (("iocfdmq",), {"lambda_minus": 0.0,
                                                       "suboptimal_in_normaliser": False}),
        "raw-loss": (("iocfdmq", "iocfod"), {"saturated": False}),
        "box-normaliser": (("iocfdmq", "iocfod"), {"state_box": STATE_BOX}),
    } | ({"squashed": (("iocfdmq", "iocfod"), {"squashed": True})} if task.bounded else {}
         ) | (JOINT_ABLATION if task.learned_dynamics else {})


@ablations.register
def _(task: ObservedPendulumTask) -> dict:
    """`joint` only: V and the latent dynamic network fitted together (the encoder stays as
    it was learned)."""
    return dict(JOINT_ABLATION)


@ablations.register
def _(task: GymTask) -> dict:
    """IOCfDMQ and IOCfOD with one change each. `squashed`: the squashed policy
    m + b tanh((phi - m) / b) and its matching loss instead of the clip
    (`FitConfig.squashed`); an RL expert's actor squashes its actions the same way.
    `wide`: a (256, 256) value network instead of the paper's (64, 64). `joint`: the
    squashed form with V and the dynamic network fitted together
    (`FitConfig.joint_dynamics`, `mixioc.core.joint`), the NLL's weight beta = 0.1
    (chosen on validation episodes of search seed 1000 on Walker2d-coverage, from
    0.01, 0.1 and 1: `benchmarks/probes/joint_dynamics.py --validation`), on the squashed
    ablation's choices."""
    return {"squashed": (("iocfdmq", "iocfod"), {"squashed": True}),
            "wide": (("iocfdmq", "iocfod"), {"hidden": (256, 256)}),
            "joint": (("iocfdmq", "iocfod"), {"squashed": True, "joint_dynamics": True,
                                              "dynamics_weight": 0.1}, "squashed")}


@ablations.register
def _(task: MixedTask) -> dict:
    """`measured`: IOCfDMQ and IOCfOD on the settings the paper-protocol sweeps were
    recorded with (`protocols.MEASURED_SETTINGS`) but for the squashed joint fit, as the
    library ran them before issue 30. `paper`: the clipped policy on the separately
    learned G, the library's defaults before issue 30."""
    before = {"suboptimal_in_normaliser": True, "suboptimal_in_regulariser": True,
              "stratified_batches": False, "margin": 1.0}
    return {"measured": (("iocfdmq", "iocfod"), before),
            "paper": (("iocfdmq", "iocfod"), {**before, "squashed": False,
                                              "joint_dynamics": False})}


# --- a sweep's files and its recorded choices ------------------------------------------------

@functools.singledispatch
def outputs(task: Task) -> dict[str, str]:
    """File names of a sweep's outputs: the returns table and figure, the paired
    comparisons' figure, and (tasks that learn their dynamics) the dynamics table and
    figure."""
    return {"returns": "results.csv", "returns_figure": f"returns_{task.slug}.png",
            "paired_figure": f"paired_{task.slug}.png",
            "dynamics": "dynamics.csv", "dynamics_figure": f"dynamics_{task.slug}.png"}


@outputs.register
def _(task: PendulumTask) -> dict[str, str]:
    base = outputs.dispatch(Task)(task)
    if task.learned_dynamics:
        return {**base, "returns_figure": f"returns_{task.slug}.png",
                "dynamics_figure": f"dynamics_{task.slug}.png"}
    return {**base, "returns_figure": "fig1_pendulum.png"}


@outputs.register
def _(task: GymTask) -> dict[str, str]:
    return {**outputs.dispatch(Task)(task), "returns": "returns.csv",
            "returns_figure": f"fig2b_{task.slug}.png",
            "dynamics": "dynamics.csv", "dynamics_figure": f"fig2a_{task.slug}.png"}


@outputs.register
def _(task: FieldTask) -> dict[str, str]:
    return {**outputs.dispatch(GymTask)(task), "returns_figure": f"returns_{task.slug}.png"}


@functools.singledispatch
def settings_key(task: Task) -> str:
    """The key of the recorded search choices the task falls back on when none is recorded
    under its own name (`mixioc search` writes them under the name): by default its own
    name; a variant that shares another task's data and settings may read that task's."""
    return task.name


@settings_key.register
def _(task: PendulumTask) -> str:
    """The known-model task's recorded choices: the learned variant differs only in G."""
    return "pendulum" if task.bounded else "pendulum-unbounded"


@settings_key.register
def _(task: GymTask) -> str:
    return task.settings_of or task.name
