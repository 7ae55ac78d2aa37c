"""The experiment engine: its cells and blocks, its files, resuming (also after a kill) and
determinism, its search and its ablations, on the pendulum and on a gymnasium task that mixioc
does not know, at tiny budgets."""

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import mixioc
from mixioc.core.methods import METHODS
from mixioc.experiments import dynamics_table, fitting, paired, records
from mixioc.experiments.blocks import fit_block
from mixioc.experiments.config import SearchConfig, SweepConfig
from mixioc.experiments.dynamics_table import run_dynamics, tabled_networks
from mixioc.experiments.executors import LocalExecutor
from mixioc.experiments.protocols import (
    RECORDED,
    check_record,
    chosen_hyper,
    default_config,
    default_search,
    fit_defaults,
)
from mixioc.experiments.search import _merged_search, run_search, search_order
from mixioc.experiments.sweep import BASE_COLUMNS, read_references, run_sweep
from mixioc.tasks import GymTask, PendulumTask

TESTS = Path(__file__).parent
TINY_FIT = mixioc.FitConfig(max_steps=100, check_every=50, joint_dynamics=False)
"""The engine's tests' fits: tiny, and on a learned system not the joint fit (the default
there, and the slowest to compile; tests/test_mixed.py and test_joint.py test it)."""


ENGINE_METHODS = ("iocfdmq", "iocfod", "iocfod-kernel", "label-blind", "bc", "bc-tuned")
"""The methods the engine's tests run: one of each trainer the paper's protocols use (the
discriminator-weighted ones, whose fits are the slowest to compile, are tested in
tests/test_weighted.py)."""


def _tiny(**changes):
    config = SweepConfig(task=PendulumTask(expert_grid=51), n_pairs=(30, 40),
                         seeds=(0, 1), suboptimal_fractions=(0.1,), episodes=4,
                         methods=ENGINE_METHODS, fit=TINY_FIT)
    return dataclasses.replace(config, **changes)


def _rows(path):
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def _without_timing(rows):
    return [{k: v for k, v in r.items() if k != "fit_seconds"} for r in rows]


def test_blocks_cover_every_cell_once():
    config = default_config("pendulum")
    cells = config.cells()
    assert len(cells) == len(set(cells)) == 9 * 7 * 5  # 3 mixes x 2 mixed methods + 3, 7 N
    assert [c for n in config.all_pairs() for c in config.block(n)] == cells
    gym = default_config("hopper")
    assert gym.all_pairs() == (40, 60, 80, 100, 120, 300, 1000, 3000, 10000)
    assert len(gym.cells()) == 9 * (4 + 1 + 1) * 5


def test_tiny_sweep_writes_its_files_and_resumes(tmp_path, monkeypatch):
    config = _tiny(n_pairs=(30,))
    summary = run_sweep(config, tmp_path, progress=False)
    rows = _rows(tmp_path / "results.csv")
    assert list(rows[0]) == list(BASE_COLUMNS) + ["fit_seconds"]
    assert len(rows) == len(config.cells())
    for name in ("fig1_pendulum.png", "paired_pendulum.png", "table.md", "summary.json",
                 "sweep.json"):
        assert (tmp_path / name).stat().st_size > 0
    table = (tmp_path / "table.md").read_text()
    assert "IOCfDMQ 90/10" in table and "95% bootstrap interval" in table
    assert summary["references"]["expert"]["mean"] > summary["references"]["random"]["mean"]
    for line in summary["lines"]:
        for point in line["points"]:  # two seeds: too few for an interval
            assert np.isnan(point["normalized_ci"]).all()
    # Each mix of IOCfDMQ against IOCfOD and BC, paired by seed, from the table's own rows.
    assert {line["label"] for line in summary["paired"]} == {"IOCfDMQ 90/10 − IOCfOD (net)",
                                                             "IOCfDMQ 90/10 − BC",
                                                             "IOCfDMQ 90/10 − BC (tuned)"}
    score = {(r["method"], int(r["n_pairs"]), int(r["seed"])): float(r["normalized_score"])
             for r in rows}
    point = summary["paired"][0]["points"][0]
    assert point["mean"] == pytest.approx(np.mean(
        [score[("iocfdmq", point["n_pairs"], s)] - score[("iocfod", point["n_pairs"], s)]
         for s in (0, 1)]), abs=1e-9)
    assert "Paired differences" in table and "Failing seeds" in table

    def refuse(*args, **kwargs):
        raise AssertionError("a finished cell was fitted again")

    monkeypatch.setattr("mixioc.experiments.sweep.run_block", refuse)
    run_sweep(config, tmp_path, progress=False)
    assert _rows(tmp_path / "results.csv") == rows
    # Each start recorded what it did: every cell, then none; the CPU and the commit.
    first, second = json.loads((tmp_path / "runs.json").read_text())
    assert (first["fits"], second["fits"]) == (len(config.cells()), 0)
    assert first["cpu"] == records.cpu_model() and first["command"] is None
    assert set(first["cpu_vector_extensions"]) <= set(records.VECTOR_EXTENSIONS)
    assert first["commit"] is None or isinstance(first["uncommitted_library_changes"], bool)
    assert first["started"] <= first["finished"] <= second["started"]
    # An unreadable record is kept aside, not overwritten.
    (tmp_path / "runs.json").write_text("{not json")
    run_sweep(config, tmp_path, progress=False)
    assert (tmp_path / "runs.json.unreadable").read_text() == "{not json"
    assert len(json.loads((tmp_path / "runs.json").read_text())) == 1


def test_sweep_refuses_a_folder_of_another_configuration(tmp_path):
    run_sweep(_tiny(n_pairs=(30,), methods=("bc",)), tmp_path, progress=False)
    with pytest.raises(mixioc.MixiocError, match="other settings"):
        run_sweep(_tiny(n_pairs=(30,), methods=("iocfod",)), tmp_path, progress=False)


def test_one_place_chooses_every_fits_system():
    """`fitting.fit_systems`, which `mixioc fit` and the sweeps' blocks both call: the known
    model; R, tau and the bounds for a method that never reads G (with the user's R where
    given, never over a known model's own); else a dynamic network per set, the same one
    learned one by one as `fit_dynamics` learns it."""
    from mixioc.core.system import NominalSystem
    from mixioc.experiments.fitting import fit_systems

    rng = np.random.default_rng(0)
    states = rng.normal(size=(40, 2))
    controls = rng.uniform(-1, 1, size=(40, 1))
    demos = mixioc.Demonstrations(states, controls, np.ones(40, bool),
                                  next_states=states + 0.05 * rng.normal(size=(40, 2)))
    known = PendulumTask(expert_grid=51)
    systems, models = fit_systems(known, "iocfdmq", [demos, demos], [0, 1])
    assert systems == [known.system()] * 2 and models == []
    with pytest.raises(mixioc.MixiocError, match="known model with its own R"):
        fit_systems(known, "iocfod", [demos], [0], control_cost=np.eye(1))
    learned = PendulumTask(expert_grid=51, learned_dynamics=True)
    (nominal,), _ = fit_systems(learned, "bc", [demos], [0])
    assert nominal == learned.nominal_system()
    (costly,), _ = fit_systems(learned, "bc", [demos], [0], control_cost=np.eye(1) * 3)
    assert isinstance(costly, NominalSystem)
    np.testing.assert_array_equal(costly.control_cost, np.eye(1) * 3)
    config = mixioc.DynamicsConfig(steps=20)
    (system,), (model,) = fit_systems(learned, "iocfod", [demos], [0], config, stacked=False)
    alone = mixioc.fit_dynamics(demos, seed=0, config=config, periods=learned.periods)
    for a, b in zip(jax.tree_util.tree_leaves(model), jax.tree_util.tree_leaves(alone),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert isinstance(system, mixioc.LearnedSystem) and system.name == learned.name


def test_methods_of_one_mix_and_seed_share_their_data(monkeypatch):
    config = _tiny(n_pairs=(30,), methods=("iocfdmq", "label-blind", "iocfod", "bc"))
    data = config.task.prepare(None)
    drawn = []
    original = PendulumTask.demonstrations

    def counted(self, data, fraction, n_pairs, seed):
        drawn.append((fraction, n_pairs, seed))
        return original(self, data, fraction, n_pairs, seed)

    monkeypatch.setattr(PendulumTask, "demonstrations", counted)
    fit_block(config, data, config.block(30), [TINY_FIT] * len(config.block(30)))
    # iocfdmq and label-blind share (0.1, seed); iocfod and bc share (0.0, seed)
    assert sorted(drawn) == [(0.0, 30, 0), (0.0, 30, 1), (0.1, 30, 0), (0.1, 30, 1)]


_CHILD = """
import os, sys
import jax
sys.path.insert(0, sys.argv[2])
# The three runs of one test share every compiled program, even the small ones.
jax.config.update("jax_compilation_cache_dir", os.environ["MIXIOC_CACHE"] + "/jax")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
import envs, mixioc
from mixioc.experiments.config import SweepConfig
from mixioc.experiments.executors import LocalExecutor
from mixioc.experiments.sweep import run_sweep
from mixioc.tasks import GymTask
task = GymTask(env_id=envs.ENV_ID, expert=sys.argv[2] + "/envs.py:expert", expert_episodes=2,
               fall_episodes=40, test_pairs=20)
config = SweepConfig(task=task, n_pairs=(40, 60), seeds=(0,), suboptimal_fractions=(0.2,),
                     episodes=3, methods=("iocfdmq", "iocfod", "bc"),
                     fit=mixioc.FitConfig(max_steps=100, check_every=50,
                                          joint_dynamics=False),
                     dynamics_fractions=(0.0, 0.2),
                     dynamics=mixioc.DynamicsConfig(steps=100))
# The run that is killed goes one block at a time, so that the kill falls between the two.
run_sweep(config, sys.argv[1], progress=False, executor=LocalExecutor(int(sys.argv[3])))
"""


@pytest.mark.slow
# The pendulum's kill and resume is tested under the Ray executor (tests/test_ray.py), whose
# driver writes the same results table; here a task without a model, with its dynamics table.
def test_sweep_killed_mid_way_resumes_to_the_same_table_as_two_blocks_on_threads(tmp_path):
    """Killed after its first block and run again, a sweep one block at a time writes the
    table of an uninterrupted sweep with two blocks at a time on threads (the local default
    on two CPUs), on a gymnasium task whose episodes are stepped in Python, so that two blocks
    sharing an environment would show."""
    env = dict(os.environ, MIXIOC_CACHE=str(tmp_path / "cache"))
    argv = [sys.executable, "-c", _CHILD]
    killed = tmp_path / "killed"
    process = subprocess.Popen(argv + [str(killed), str(TESTS), "1"], env=env)
    deadline = time.time() + 180
    while time.time() < deadline and process.poll() is None:
        if (killed / "returns.csv").exists() and len(_rows(killed / "returns.csv")) >= 1:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    partial = _rows(killed / "returns.csv")
    assert 0 < len(partial) < 6, len(partial)  # killed after the first block, before the second
    subprocess.run(argv + [str(killed), str(TESTS), "1"], env=env, check=True)
    whole = tmp_path / "whole"
    subprocess.run(argv + [str(whole), str(TESTS), "2"], env=env, check=True)
    resumed, uninterrupted = _rows(killed / "returns.csv"), _rows(whole / "returns.csv")
    assert len(resumed) == 6
    # Same seed, same machine: every measured figure is bit-identical; only wall time differs.
    assert _without_timing(resumed) == _without_timing(uninterrupted)
    assert not list(killed.glob(".*.tmp"))
    # A task without a model: its dynamics are learned and measured too.
    assert list(resumed[0]) == list(BASE_COLUMNS) + ["policy_error", "fit_seconds"]
    assert all(np.isfinite(float(r["policy_error"])) for r in resumed)
    dynamics = _rows(whole / "dynamics.csv")
    assert len(dynamics) == 2 * 2 and _rows(killed / "dynamics.csv") == dynamics
    assert all(0 < float(r["error_optimal"]) < 1 for r in dynamics)
    for name in ("fig2a_mixioc-test-Balance-v0.png", "fig2b_mixioc-test-Balance-v0.png"):
        assert (whole / name).stat().st_size > 0
    refs = json.loads((whole / "summary.json").read_text())["references"]
    assert refs["expert"]["mean"] > 90 > refs["random"]["mean"]  # 100 steps up vs falls


def test_blocks_fill_the_dynamics_table_as_it_would_fit_itself(tmp_path, monkeypatch):
    """The dynamics table's rows at the shares a sweep's blocks learn (its mix, and the
    optimal pairs alone at share 0) come from the blocks' own dynamic networks; run_dynamics
    fits only the share that no block learns, and the table equals the one it fits alone."""
    import envs

    task = GymTask(env_id=envs.ENV_ID, expert=f"{TESTS}/envs.py:expert", expert_episodes=2,
                   fall_episodes=40, test_pairs=20)
    config = SweepConfig(task=task, n_pairs=(40,), seeds=(0, 1),
                         suboptimal_fractions=(0.2,), episodes=2,
                         methods=("iocfdmq", "iocfod"), fit=TINY_FIT,
                         dynamics_fractions=(0.0, 0.2, 0.5),
                         dynamics=mixioc.DynamicsConfig(steps=100))
    fitted = []
    original = fitting.fit_dynamics_many

    def counted(sets, seeds, *rest):
        fitted.append((len(sets), sets[0].n))
        return original(sets, seeds, *rest)

    monkeypatch.setattr(fitting, "fit_dynamics_many", counted)  # a block's networks
    monkeypatch.setattr(dynamics_table, "fit_dynamics_many", counted)  # the rows left over
    run_sweep(config, tmp_path / "sweep", progress=False)
    # The block: 2 seeds x (the 20% mix, IOCfOD's optimal pairs); then share 0.5 alone.
    assert fitted == [(4, 40), (2, 40)]
    swept = _rows(tmp_path / "sweep" / "dynamics.csv")
    assert len(swept) == 3 * 2 and {r["n_pairs"] for r in swept} == {"40"}
    fitted.clear()
    alone = tmp_path / "alone"
    alone.mkdir()
    data = task.prepare(tmp_path / "sweep", seeds=config.seeds)
    run_dynamics(config, data, alone, progress=False)
    assert fitted == [(6, 40)]
    assert _rows(alone / "dynamics.csv") == swept


def test_a_block_network_fills_only_the_table_rows_of_its_own_draw():
    """A draw's network is the table's row only at exactly the table's share (0.126 and
    0.13 are both written 0.13, but are other draws), and not at an N the table does not
    hold. Every method's network learns from its whole draw (issue 30), so IOCfOD's at a
    share is that share's."""
    config = _tiny(n_pairs=(30,), extended_pairs=(60,), dynamics_fractions=(0.0, 0.13))
    learned = {(0.126, 30, 0): "0.126 mix", (0.13, 30, 0): "0.13 mix",
               (0.0, 30, 0): "optimal pairs", (0.5, 30, 1): "another share",
               (0.13, 60, 0): "extended N"}
    assert tabled_networks(config, learned) == [(0.13, 30, 0, "0.13 mix"),
                                        (0.0, 30, 0, "optimal pairs")]


def test_each_thread_steps_environments_of_its_own():
    """Environments are pooled per thread: two block threads never get the same object,
    and one thread gets its own back."""
    import threading

    import envs

    from mixioc.tasks import gym

    pools = {}

    def take(name):
        pools[name] = gym.environments(envs.ENV_ID, 3)

    threads = [threading.Thread(target=take, args=(n,)) for n in ("a", "b")]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not {id(e) for e in pools["a"]} & {id(e) for e in pools["b"]}
    mine = gym.environments(envs.ENV_ID, 2)
    assert gym.environments(envs.ENV_ID, 2) == mine and not {id(e) for e in mine} & {
        id(e) for e in pools["a"] + pools["b"]}


def test_a_failing_block_on_threads_is_raised_after_the_others_are_handed_back():
    started = []

    def run(block):
        started.append(block)
        if block == "bad":
            raise ValueError("this block fails")
        time.sleep(0.2)
        return block.upper()

    handed = []
    with pytest.raises(ValueError, match="this block fails"):
        for block, result in LocalExecutor(2).map(run, ["a", "bad", "b", "c"]):
            handed.append((block, result))
    # "a" ran beside the failure and is handed back; nothing starts after the failure.
    assert handed == [("a", "A")] and sorted(started) == ["a", "bad"]
    with pytest.raises(mixioc.MixiocError, match="workers must be a positive integer"):
        LocalExecutor(0)


def test_a_search_of_some_methods_builds_on_the_recorded_choices(tmp_path, monkeypatch):
    grid = ((("weight_decay", 1e-4), ("keep_best", 0.0)), (("weight_decay", 1e-2),
                                                            ("keep_best", 1.0)))
    monkeypatch.setitem(METHODS, "bc-tuned",
                        dataclasses.replace(METHODS["bc-tuned"], search_grid=grid))
    protocol = SearchConfig(n_pairs=(30,), seeds=(5,), episodes=3)
    result = run_search("pendulum", tmp_path / "chosen.json", progress=False,
                        protocol=protocol, config=_tiny(methods=("bc-tuned",)))
    assert list(result["chosen"]) == ["bc-tuned"] and len(result["table"]) == 2
    recorded_bc = dict(dict(chosen_hyper("pendulum"))["bc"])
    assert result["chosen"]["bc-tuned"]["learning_rate"] == recorded_bc["learning_rate"]


def test_search_runs_every_method_and_records_its_choices(tmp_path, monkeypatch):
    small = {"iocfod": ((("learning_rate", 1e-3),), (("learning_rate", 3e-3),)),
             "iocfdmq": ((("lambda_minus", 0.1),), (("lambda_minus", 1.0),)),
             "label-blind": ((("learning_rate", 3e-3),),),
             "bc": ((("learning_rate", 3e-3),),),
             "bc-tuned": ((("weight_decay", 1e-3),),),
             "iocfod-kernel": ((("kernel_width", 0.5),), (("kernel_width", 1.0),))}
    for name, grid in small.items():
        monkeypatch.setitem(METHODS, name, dataclasses.replace(METHODS[name], search_grid=grid))
    protocol = SearchConfig(n_pairs=(30,), seeds=(5,), episodes=3)
    path = tmp_path / "chosen.json"
    result = run_search("pendulum", path, progress=False, protocol=protocol,
                        config=_tiny())
    assert set(result["chosen"]) == set(small)
    # every grid point is fit and scored on its own: two learning rates, two scores
    scores = [r["validation_return"] for r in result["table"] if r["method"] == "iocfod"]
    assert len(scores) == 2 and scores[0] != scores[1]
    best = max(range(2), key=lambda i: scores[i])
    assert result["chosen"]["iocfod"]["learning_rate"] == (1e-3, 3e-3)[best]
    # IOCfDMQ searches on top of IOCfOD's choice (same network and optimiser)
    assert result["chosen"]["iocfdmq"]["learning_rate"] == result["chosen"]["iocfod"][
        "learning_rate"]
    # ... and tuned BC on top of BC's
    assert result["chosen"]["bc-tuned"] == {"learning_rate": 3e-3, "weight_decay": 1e-3}
    assert len(result["table"]) == sum(len(g) for g in small.values())
    recorded = json.loads(path.read_text())
    assert recorded["pendulum"]["chosen"] == result["chosen"]
    # The record is what reproduce reads back with --hyperparameters.
    config = default_config("pendulum", hyperparameters=path)
    assert config.fit_config("iocfdmq").lambda_minus == result["chosen"]["iocfdmq"][
        "lambda_minus"]

    # Under an ablation: only its methods, its settings fixed under every point (so the scores
    # change) but never recorded as choices, and kept apart from the main search.
    boxed = run_search("pendulum", path, ablation="box-normaliser", progress=False,
                       protocol=protocol, hyperparameters=path,
                       config=dataclasses.replace(_tiny(), methods=("iocfdmq", "iocfod")))
    assert set(boxed["chosen"]) == {"iocfod", "iocfdmq"}
    assert all("state_box" not in row for row in boxed["table"])
    plain = [r["validation_return"] for r in result["table"] if r["method"] == "iocfod"]
    assert [r["validation_return"] for r in boxed["table"] if r["method"] == "iocfod"] != plain
    recorded = json.loads(path.read_text())
    assert recorded["pendulum/box-normaliser"]["chosen"] == boxed["chosen"]
    assert recorded["pendulum"]["chosen"] == result["chosen"]
    # An ablation without IOCfOD builds IOCfDMQ on the main search's IOCfOD choice.
    hinge = run_search("pendulum", path, ablation="no-hinge", progress=False,
                       protocol=protocol, hyperparameters=path,
                       config=dataclasses.replace(_tiny(), methods=("iocfdmq",)))
    assert set(hinge["chosen"]) == {"iocfdmq"}
    main = result["chosen"]["iocfod"]
    assert {k: hinge["chosen"]["iocfdmq"][k] for k in main} == main
    # A search of one method on top of the main record replaces only that method's part,
    # however many partial records it writes on the way.
    again = run_search("pendulum", path, progress=False, protocol=protocol,
                       config=_tiny(methods=("bc",)), command="bc only")
    merged = json.loads(path.read_text())["pendulum"]
    assert merged["chosen"] == result["chosen"] | again["chosen"]
    assert merged["commands"] == ["mixioc search pendulum", "bc only"]
    assert merged["seconds"] == pytest.approx(recorded["pendulum"]["seconds"] + again["seconds"])
    assert [r for r in merged["table"] if r["method"] != "bc"] == [
        r for r in recorded["pendulum"]["table"] if r["method"] != "bc"]


def test_a_search_of_some_methods_keeps_the_others_choices():
    old = {"chosen": {"iocfod": {"learning_rate": 0.001}, "bc": {"learning_rate": 0.01}},
           "table": [{"method": "iocfod", "validation_return": 1.0},
                     {"method": "bc", "validation_return": 2.0}],
           "seconds": 10.0, "command": "mixioc search x", "protocol": {"n_pairs": [120]}}
    new = {"chosen": {"bc": {"learning_rate": 0.003}},
           "table": [{"method": "bc", "validation_return": 3.0}],
           "seconds": 5.0, "command": "mixioc search x --methods bc",
           "protocol": {"n_pairs": (120,)}}  # a new search's protocol holds tuples
    merged = _merged_search(old, new)
    assert merged["chosen"] == {"iocfod": {"learning_rate": 0.001}, "bc": {"learning_rate": 0.003}}
    assert [r["validation_return"] for r in merged["table"]] == [1.0, 3.0]
    assert merged["seconds"] == 15.0
    assert merged["commands"] == ["mixioc search x", "mixioc search x --methods bc"]
    # every method searched again, or another protocol: the new record alone
    everything = dict(new, chosen={"iocfod": {}, "bc": {}})
    assert _merged_search(old, everything) is everything
    assert _merged_search(old, dict(new, protocol={"n_pairs": (40,)}))["chosen"] == {
        "bc": {"learning_rate": 0.003}}


def test_search_never_writes_the_package_record(tmp_path):
    before = RECORDED.read_bytes()
    with pytest.raises(mixioc.MixiocError, match="read-only"):
        run_search("pendulum", RECORDED, progress=False)
    assert RECORDED.read_bytes() == before


def test_search_order_puts_a_method_after_the_one_it_builds_on():
    assert search_order(("iocfdmq", "bc", "iocfod")) == ["iocfod", "iocfdmq", "bc"]
    assert search_order(("iocfdmq",)) == ["iocfdmq"]


def test_a_task_class_that_still_defines_its_protocol_is_refused():
    """Task's protocol members moved to `task_protocols`; a user's task class that still
    defines one would have it silently ignored, so it is refused in one line."""

    @dataclasses.dataclass(frozen=True)
    class Old(PendulumTask):
        def protocol(self, quick=False):
            return {"seeds": (7,)}

    for make in (lambda: default_config(Old()), lambda: fit_defaults(Old(), "bc"),
                 lambda: default_search(Old())):
        with pytest.raises(mixioc.MixiocError, match="Old defines protocol, which Task no "
                                                     "longer reads"):
            make()


def test_ablations_run_only_their_methods_with_only_their_settings_changed():
    from mixioc.experiments.task_protocols import ablations

    base = default_config("pendulum")
    for name, (methods, changed) in ablations(PendulumTask()).items():
        config = default_config("pendulum", ablation=name)
        assert config.methods == methods
        own = dict(chosen_hyper("pendulum", name))  # its own search, if recorded
        for method in methods:
            settings = dict(own.get(method, dict(base.hyper).get(method, ())))
            expected = base.fit.replace(**settings).replace(**changed)
            assert config.fit_config(method) == expected, (name, method)
        assert config.digest() != base.digest()
        # Its name goes into captions and figure titles, not into the digest.
        assert config.label == f"ablation {name}"
        assert dataclasses.replace(config, label="").digest() == config.digest()
    with pytest.raises(mixioc.MixiocError, match="unknown ablation"):
        default_config("pendulum", ablation="no-such-thing")
    with pytest.raises(mixioc.MixiocError, match="unknown ablation"):
        default_config("hopper", ablation="no-hinge")
    gym_base = default_config("hopper")
    # A later FitConfig field stays out of the digest at its default (recorded folders
    # resume), and counts once it is changed.
    assert dataclasses.replace(gym_base, fit=gym_base.fit.replace(
        dynamics_weight=0.2)).digest() != gym_base.digest()
    for name, changed in (("squashed", {"squashed": True}), ("wide", {"hidden": (256, 256)})):
        config = default_config("hopper", ablation=name)
        assert config.methods == ("iocfdmq", "iocfod")
        for method in config.methods:
            assert config.fit_config(method) == gym_base.fit_config(method).replace(**changed)


def test_a_variant_reads_its_own_search_before_the_one_it_takes_settings_from(tmp_path):
    path = tmp_path / "chosen.json"
    path.write_text(json.dumps({"hopper": {"chosen": {"iocfod": {"learning_rate": 0.01}}},
                                "hopper/squashed": {"chosen": {"iocfod": {"margin": 0.5}}}}))
    coverage = default_config("hopper-coverage", hyperparameters=path)
    assert coverage.fit_config("iocfod").learning_rate == 0.01  # none of its own: hopper's
    squashed = default_config("hopper-coverage", ablation="squashed",
                              hyperparameters=path)
    assert squashed.fit_config("iocfod").margin == 0.5 and squashed.fit_config(
        "iocfod").squashed
    # The joint ablation is built on the squashed one: it starts from that one's choices.
    joint = default_config("hopper-coverage", ablation="joint", hyperparameters=path)
    assert joint.fit_config("iocfod") == squashed.fit_config("iocfod").replace(
        joint_dynamics=True, dynamics_weight=0.1)
    assert joint.digest() != squashed.digest()
    recorded = json.loads(path.read_text())
    recorded["hopper"]["chosen"]["bc"] = {"learning_rate": 0.02}
    recorded["hopper-coverage"] = {"chosen": {"iocfod": {"learning_rate": 0.001}}}
    path.write_text(json.dumps(recorded))
    coverage = default_config("hopper-coverage", hyperparameters=path)
    assert coverage.fit_config("iocfod").learning_rate == 0.001  # its own search wins
    assert coverage.fit_config("bc").learning_rate == 0.02  # method by method
    assert default_config("hopper", hyperparameters=path).fit_config(
        "iocfod").learning_rate == 0.01


def test_a_record_without_the_tasks_choices_is_refused(tmp_path, capsys):
    from mixioc.cli import main

    path = tmp_path / "chosen.json"
    path.write_text(json.dumps({"walker2d-coverage/squashed": {"chosen": {
        "iocfod": {"learning_rate": 0.003}}}}))
    out = tmp_path / "sweep"
    # Without the ablation the file holds nothing for the task: every method would silently
    # run on FitConfig's defaults.
    for argv in (["reproduce", "walker2d-coverage"], ["search", "walker2d-coverage"],
                 ["reproduce", "hopper-coverage", "--ablation", "squashed"]):
        assert main([*argv, "--hyperparameters", str(path), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "holds no choices for" in err
        assert not out.exists()
    check_record("walker2d-coverage", path, "squashed")  # its ablation's are there
    path.write_text(json.dumps({"walker2d": {"chosen": {"bc": {"learning_rate": 0.01}}}}))
    check_record("walker2d-coverage", path)  # the task it takes its settings from


def test_bootstrap_interval_brackets_the_mean_and_handles_few_seeds():
    low, high = paired.bootstrap_ci([0.1, 0.5, 0.9, 0.3, 0.7])
    assert low < 0.5 < high and 0.1 <= low and high <= 0.9
    assert paired.bootstrap_ci([0.4] * 5) == (0.4, 0.4)
    assert all(np.isnan(paired.bootstrap_ci([0.1, 0.4, 0.9, 0.3])))  # too few for one
    # seeded: the same values give the same interval
    values = [1.0, 2.0, 4.0, 3.0, 7.0]
    assert paired.bootstrap_ci(values) == paired.bootstrap_ci(values)


def test_bootstrap_interval_covers_the_mean_about_as_often_as_it_says():
    """Ten seeds from a normal distribution: the 95% interval holds the true mean in about
    95% of repetitions (BCa undercovers a little at n = 10; measured 0.89 over 300)."""
    rng = np.random.default_rng(1)
    hits = [low <= 0.3 <= high for low, high in
            (paired.bootstrap_ci(rng.normal(0.3, 0.2, 10), resamples=2000) for _ in range(300))]
    assert 0.85 <= np.mean(hits) <= 0.99


def _score_rows(method, fraction, scores, n_pairs=100):
    return [{"method": method, "suboptimal_fraction": f"{fraction:.2f}", "n_pairs": n_pairs,
             "seed": seed, "normalized_score": f"{score:.4f}"}
            for seed, score in enumerate(scores)]


def test_paired_differences_pair_seeds_and_count_failures():
    base = np.linspace(0.2, 0.9, 10)
    rows = (_score_rows("iocfod", 0.0, base) + _score_rows("iocfdmq", 0.1, base + 0.1)
            + _score_rows("iocfdmq", 0.3, base[::-1]))
    by_share = {line["suboptimal_fraction"]: line
                for line in paired.paired_differences(rows, "iocfdmq", "iocfod")}
    shifted = by_share[0.1]["points"][0]
    assert shifted["mean"] == pytest.approx(0.1) and shifted["ci"] == pytest.approx([0.1, 0.1])
    assert (shifted["ahead"], shifted["behind"], shifted["seeds"]) == (10, 0, 10)
    assert shifted["baseline_failing"] == int(np.sum(base < 0.5)) == 4
    assert shifted["failing"] == int(np.sum(base + 0.1 < 0.5))
    assert by_share[0.1]["label"] == "IOCfDMQ 90/10 − IOCfOD (net)"
    reversed_ = by_share[0.3]["points"][0]  # same scores, other seeds: mean 0, unpaired noise
    assert reversed_["mean"] == pytest.approx(0.0, abs=1e-9)
    assert reversed_["ci"][0] < 0 < reversed_["ci"][1]
    # Across sweeps a mix pairs with the same mix (an ablation against the full method),
    # on the seeds both ran.
    ablation = _score_rows("iocfdmq", 0.1, base[:6])
    (line,) = paired.paired_differences(rows, "iocfdmq", "iocfdmq", ablation)[:1]
    assert line["points"][0]["seeds"] == 6 and line["points"][0]["mean"] == pytest.approx(0.1)
    # One mix against another of the same sweep: 10% minus 30% at each seed.
    (mixes,) = paired.paired_differences(rows, "iocfdmq", "iocfdmq", share=0.1,
                                         baseline_share=0.3)
    assert mixes["points"][0]["mean"] == pytest.approx(np.mean(base + 0.1 - base[::-1]))
    assert mixes["label"] == "IOCfDMQ 90/10 − IOCfDMQ 70/30"
    with pytest.raises(mixioc.MixiocError, match="several mixes"):
        paired.paired_differences(rows, "iocfod", "iocfdmq")
    table = paired.paired_table(list(by_share.values()))
    assert "+0.10 [+0.10, +0.10] 10/0" in table and "of 10" in table


def test_paired_dynamics_set_each_mix_against_the_optimal_pairs_of_its_draw():
    rows = [{"suboptimal_fraction": f"{f:.2f}", "n_pairs": 80, "seed": s,
             "error_optimal": 0.3 - f * 0.1 + 0.01 * s, "error_suboptimal": 1.0 - f}
            for f in (0.0, 0.1, 0.5) for s in range(6)]
    lines = paired.paired_dynamics(rows)
    assert [line["suboptimal_fraction"] for line in lines] == [0.1, 0.5]
    point = lines[1]["points"][0]
    assert point["mean"] == pytest.approx(-0.05) and point["behind"] == 6
    assert "failing" not in point
    assert paired.paired_dynamics(rows, "suboptimal")[0]["points"][0]["mean"] == pytest.approx(
        -0.1)
    assert "-0.050 [-0.050, -0.050] 0/6" in paired.paired_table(lines, digits=3)


def test_compare_pairs_an_ablation_with_the_full_method(tmp_path, capsys):
    from mixioc.cli import main

    full = _tiny(n_pairs=(30,), methods=("iocfdmq",))
    no_hinge = dataclasses.replace(full, hyper=(("iocfdmq", (("lambda_minus", 0.0),)),))
    run_sweep(full, tmp_path / "full", progress=False)
    run_sweep(no_hinge, tmp_path / "no-hinge", progress=False)
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "full"), str(tmp_path / "no-hinge"), "--method",
                 "iocfdmq", "--json", str(tmp_path / "paired.json")]) == 0
    printed = capsys.readouterr().out
    assert "10%: iocfdmq (full) − iocfdmq (no-hinge)" in printed
    (line,) = json.loads((tmp_path / "paired.json").read_text())
    scores = {(r["seed"], folder): float(r["normalized_score"]) for folder in ("full", "no-hinge")
              for r in _rows(tmp_path / folder / "results.csv")}
    assert line["points"][0]["mean"] == pytest.approx(np.mean(
        [scores[(s, "full")] - scores[(s, "no-hinge")] for s in ("0", "1")]), abs=1e-9)
    # A sweep of another task shares no pairs with these: refused in one line.
    other = tmp_path / "other"
    other.mkdir()
    manifest = json.loads((tmp_path / "full" / "sweep.json").read_text())
    manifest["draws"] = "another task"
    (other / "sweep.json").write_text(json.dumps(manifest))
    (other / "results.csv").write_text((tmp_path / "full" / "results.csv").read_text())
    assert main(["compare", str(tmp_path / "full"), str(other), "--method", "iocfdmq"]) == 2
    assert "differ in draws" in capsys.readouterr().err
    assert main(["compare", str(tmp_path / "full"), str(tmp_path), "--method", "iocfdmq"]) == 2
    assert "holds no sweep" in capsys.readouterr().err


@pytest.mark.slow
def test_learned_dynamics_rung_runs_and_pairs_with_the_known_model(tmp_path, capsys):
    """The ladder's first rung end to end on a tiny budget: the pendulum with F and G learned
    writes each fit's policy error and each dynamic network's G error, and pairs seed by seed
    with the known-model sweep of the same draws; behaviour cloning, which never reads G, is
    the same fit in both."""
    from mixioc.cli import main

    methods = ("iocfdmq", "iocfod", "bc")
    known = _tiny(n_pairs=(40,), methods=methods)
    learned = dataclasses.replace(
        known, task=PendulumTask(expert_grid=51, learned_dynamics=True),
        dynamics=mixioc.DynamicsConfig(steps=100), dynamics_fractions=(0.0, 0.1))
    run_sweep(known, tmp_path / "known", progress=False)
    summary = run_sweep(learned, tmp_path / "learned", progress=False)
    rows = _rows(tmp_path / "learned" / "results.csv")
    assert len(rows) == 3 * 2 and all(float(r["policy_error"]) >= 0 for r in rows)
    dynamics = _rows(tmp_path / "learned" / "dynamics.csv")
    assert len(dynamics) == 2 * 2 and all(0 < float(r["g_error"]) < 10 for r in dynamics)
    assert summary["dynamics"][0]["points"][0]["g_error_mean"] > 0
    assert "simulator's one-step G" in (tmp_path / "learned" / "table.md").read_text()
    bc = [{k: v for k, v in r.items() if k in ("seed", "average_return")}
          for folder in ("known", "learned") for r in _rows(tmp_path / folder / "results.csv")
          if r["method"] == "bc"]
    assert bc[:2] == bc[2:]
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "learned"), str(tmp_path / "known"),
                 "--method", "iocfod"]) == 0
    assert "iocfod (learned) − iocfod (known)" in capsys.readouterr().out


@pytest.mark.parametrize("content", [b"", b"{not json", b"\xff\xfe", b"[1, 2]",
                                     b'{"expert": {"mean": 1.0}}',
                                     b'{"expert": {"mean": "1"}, "random": {"mean": 0.0}}',
                                     b'{"expert": {"mean": NaN}, "random": {"mean": 0.0}}',
                                     b'{"expert": {"mean": true}, "random": {"mean": 0.0}}'])
def test_damaged_references_are_not_read(tmp_path, content):
    # The sweep measures them again (`_references`) where this gives None.
    path = tmp_path / "references.json"
    path.write_bytes(content)
    assert read_references(path) is None


def test_references_are_read_back_and_a_missing_file_is_none(tmp_path):
    assert read_references(tmp_path / "missing.json") is None
    path = tmp_path / "references.json"
    path.write_text('{"expert": {"mean": 3.5, "std": 1.0}, "random": {"mean": -2}}')
    assert read_references(path)["random"]["mean"] == -2
