"""The field's mixed-quality protocols (issue 32, `mixioc.tasks.field`): what each seed's
draw holds, who reads which labels, and how a sweep runs every method on one draw."""

import dataclasses

import numpy as np
import pytest

from mixioc.core.data import Demonstrations
from mixioc.core.errors import MixiocError
from mixioc.core.methods import get_method
from mixioc.experiments.protocols import default_config
from mixioc.experiments.report import markdown_table, summarise
from mixioc.tasks.field import FieldTask, field_draw, field_task
from mixioc.tasks.gym import SeedPool
from mixioc.tasks.mujoco import HOPPER

LENGTH = 100  # pairs of a synthetic expert episode


def _pool(expert_episodes=40, random_episodes=80, seed=0):
    """Hopper-sized pools: expert episodes of LENGTH pairs (ids 1000...), random ones of 5
    to 30 pairs (ids 5000...), each pair's state tagging its episode and step."""
    rng = np.random.default_rng(seed)

    def episodes(ids, lengths, optimal):
        parts = []
        for i, n in zip(ids, lengths, strict=True):
            states = np.zeros((n, 11))
            states[:, 0], states[:, 1] = i, np.arange(n)
            parts.append(Demonstrations(states, rng.uniform(-0.5, 0.5, (n, 3)),
                                        np.full(n, optimal), episode_ids=np.full(n, i),
                                        next_states=states + 0.01))
        joined = Demonstrations.concatenate(parts)
        return dataclasses.replace(joined, episode_ids=np.concatenate(
            [np.full(n, i) for i, n in zip(ids, lengths, strict=True)]))

    return SeedPool(episodes(range(1000, 1000 + expert_episodes), [LENGTH] * expert_episodes,
                             True),
                    episodes(range(5000, 5000 + random_episodes),
                             rng.integers(5, 31, random_episodes), False))


def _task(kind, **changes):
    return dataclasses.replace(field_task(HOPPER, kind), **changes)


def test_a_pool_draw_is_k_labelled_episodes_and_a_supplement_of_expert_and_random_ones():
    task, pool = _task("pool"), _pool()
    one = field_draw(pool, task, 1, 0.8, seed=0)
    # K = 1: one labelled episode, 10 in the supplement: 2 expert (unlabelled), 8 random
    # episodes' worth of random pairs (20 each), labelled sub-optimal.
    assert one.n_optimal == LENGTH
    assert int(one.unlabelled.sum()) == 2 * LENGTH
    assert int(one.labelled_suboptimal.sum()) == 8 * task.random_length
    assert one.n == 3 * LENGTH + 8 * task.random_length
    labelled = set(one.states[one.optimal, 0])
    assert labelled == {1000.0}
    assert set(one.states[one.unlabelled, 0]) == {1001.0, 1002.0}
    assert np.all(one.states[one.labelled_suboptimal, 0] >= 5000)
    # A larger K's labelled episodes hold a smaller K's; every seed's draw has one size.
    three = field_draw(pool, task, 3, 0.8, seed=0)
    assert labelled <= set(three.states[three.optimal, 0])
    assert field_draw(_pool(seed=1), task, 3, 0.8, seed=1).n == three.n
    # A pure function of its arguments.
    again = field_draw(pool, task, 3, 0.8, seed=0)
    np.testing.assert_array_equal(again.states, three.states)
    np.testing.assert_array_equal(again.controls, three.controls)


def test_the_random_pairs_are_whole_episodes_in_order_the_last_cut_keeping_its_fall():
    task, pool = _task("pool"), _pool()
    draw = field_draw(pool, task, 1, 0.8, seed=0)
    bad = draw.states[draw.labelled_suboptimal]
    episodes = list(dict.fromkeys(bad[:, 0]))
    assert episodes == sorted(episodes) and episodes[0] == 5000
    for episode in episodes[:-1]:  # whole
        assert np.sum(pool.suboptimal.states[:, 0] == episode) == np.sum(bad[:, 0] == episode)
    last = pool.suboptimal.states[pool.suboptimal.states[:, 0] == episodes[-1], 1]
    kept = bad[bad[:, 0] == episodes[-1], 1]
    assert kept.max() == last.max()  # its fall kept


def test_a_noisy_expert_draw_keeps_the_experts_states_and_transitions_with_random_controls():
    task, pool = _task("noisy-expert"), _pool()
    assert task.ratio == 15
    draw = field_draw(pool, task, 1, 1.0 / 3.0, seed=0)
    # ISW-BC's official recipe per labelled episode: 10 clean and 5 relabelled episodes.
    assert draw.n_optimal == LENGTH and int(draw.unlabelled.sum()) == 10 * LENGTH
    bad = draw.labelled_suboptimal
    assert int(bad.sum()) == 5 * LENGTH
    assert set(draw.states[bad, 0]) == set(range(1011, 1016))
    low, high = task.control_bounds
    assert np.all(draw.controls[bad] >= low) and np.all(draw.controls[bad] <= high)
    # The dynamics learn from what was executed: the expert's own controls.
    source = pool.optimal.subset(np.flatnonzero(np.isin(pool.optimal.states[:, 0],
                                                        np.arange(1011, 1016))))
    np.testing.assert_array_equal(draw.executed_controls[bad], source.controls)
    np.testing.assert_array_equal(draw.next_states[bad], source.next_states)
    assert np.mean(np.abs(draw.controls[bad] - source.controls)) > 0.1
    good = ~bad
    np.testing.assert_array_equal(draw.executed_controls[good], draw.controls[good])


def test_a_share_that_leaves_a_part_empty_draws_without_it():
    pool = _pool()
    clean = field_draw(pool, _task("noisy-expert"), 1, 0.0, seed=0)  # no random controls
    assert clean.n_optimal == LENGTH and int(clean.unlabelled.sum()) == 15 * LENGTH
    assert not clean.labelled_suboptimal.any()
    random = field_draw(pool, _task("pool"), 1, 0.95, seed=0)  # round(9.5): no expert left
    assert random.n == LENGTH + 10 * 20 and int(random.labelled_suboptimal.sum()) == 200


def test_a_subsampled_draw_keeps_one_expert_pair_in_twenty_and_the_random_episodes_whole():
    task, pool = _task("subsampled"), _pool()
    draw = field_draw(pool, task, 1, 0.8, seed=0)
    per = LENGTH // task.subsample
    assert draw.n_optimal == per and int(draw.unlabelled.sum()) == 2 * per
    steps = draw.states[draw.optimal, 1]
    assert np.all(np.diff(steps) == task.subsample) and 0 <= steps[0] < task.subsample
    assert int(draw.labelled_suboptimal.sum()) == 8 * task.random_length


def test_each_method_reads_the_labels_the_protocol_gives_it():
    draw = field_draw(_pool(), _task("pool"), 1, 0.8, seed=0)
    random = draw.labelled_suboptimal
    plus, minus = get_method("iocfdmq").weights(draw)
    np.testing.assert_array_equal(plus, draw.optimal)
    np.testing.assert_array_equal(minus, random)  # the unlabelled expert episodes skipped
    assert get_method("iocfod").training_pairs(draw).n == draw.n  # dynamics: every pair
    np.testing.assert_array_equal(get_method("iocfod").weights(draw)[1], 0.0)
    assert get_method("bc-tuned").training_pairs(draw).n == draw.n_optimal
    for name in ("dwbc", "iswbc"):
        expert, other = get_method(name).weights(draw)
        np.testing.assert_array_equal(expert, draw.optimal)
        assert np.all(other[~draw.optimal] == 1.0)  # the random and the unlabelled alike
    np.testing.assert_array_equal(get_method("bc-all").weights(draw)[0], 1.0)


def test_pools_too_small_for_a_k_are_refused_in_one_line():
    task = _task("pool")
    with pytest.raises(MixiocError, match="K=10 .* takes 30 expert episodes"):
        field_draw(_pool(expert_episodes=20), task, 10, 0.8, seed=0)
    with pytest.raises(MixiocError, match="protocol must be one of"):
        FieldTask(env_id="Hopper-v5", kind="gail")


def _rows(config):
    rng = np.random.default_rng(0)
    rows = []
    for cell in config.cells():
        score = rng.uniform() + (0.3 if cell.method == "iocfdmq" else 0.0)
        rows.append({"method": cell.method, "suboptimal_fraction": f"{cell.fraction:.2f}",
                     "n_pairs": cell.n_pairs, "seed": cell.seed,
                     "average_return": f"{1000 * score:.4f}",
                     "normalized_score": f"{score:.4f}", "policy_error": "0.1",
                     "fit_g_error": "0.3", "fit_seconds": "1.0"})
    return rows


def test_a_field_sweep_runs_every_method_on_one_draw_and_pairs_it_with_itself():
    config = default_config("hopper-pool")
    assert config.one_draw and config.axis == "K" and config.n_pairs == (1, 3, 10)
    assert {c.fraction for c in config.cells()} == {0.8}
    assert len(config.cells()) == 6 * 3 * 10
    # The flag and the axis's name stay out of every other sweep's digest.
    plain = default_config("hopper")
    assert plain.digest() == dataclasses.replace(plain, axis="K").digest()
    assert dataclasses.replace(config, axis="N").digest() == config.digest()
    assert dataclasses.replace(config, one_draw=False).digest() != config.digest()
    summary = summarise(_rows(config), {"expert": {"mean": 1000.0, "std": 0.0},
                                        "random": {"mean": 0.0, "std": 0.0}}, config)
    assert {line["label"] for line in summary["lines"]} == {
        get_method(m).label for m in config.methods}
    assert [line["label"] for line in summary["paired"]] == [
        f"IOCfDMQ − {get_method(m).label}" for m in config.methods[1:]]
    assert all(p["seeds"] == 10 for line in summary["paired"] for p in line["points"])
    table = markdown_table(summary)
    assert "| method | K=1 | K=3 | K=10 |" in table and "| comparison | K=1 |" in table


def test_a_field_sweep_with_several_shares_names_each_and_pairs_share_with_share():
    config = dataclasses.replace(default_config("hopper-pool", quick=True),
                                 suboptimal_fractions=(0.5, 0.8))
    assert isinstance(config.task, FieldTask)
    summary = summarise(_rows(config), {"expert": {"mean": 1000.0, "std": 0.0},
                                        "random": {"mean": 0.0, "std": 0.0}}, config)
    assert {line["label"] for line in summary["lines"] if line["method"] == "bc-tuned"} == {
        "BC (tuned) 50/50", "BC (tuned) 20/80"}
    against_bc = [line["label"] for line in summary["paired"] if line["baseline"] == "bc-all"]
    assert against_bc == ["IOCfDMQ 50/50 − BC-all 50/50", "IOCfDMQ 20/80 − BC-all 20/80"]


def test_the_cli_names_a_protocol_only_for_a_gymnasium_task_with_an_expert():
    from mixioc.cli.reproduce import with_protocol
    from mixioc.tasks.registry import get_task

    assert with_protocol(get_task("walker2d"), "subsampled").name == "walker2d-subsampled"
    built = with_protocol(get_task("inverted-pendulum"), "pool")
    assert isinstance(built, FieldTask) and built.kind == "pool"
    for name in ("pendulum", "hopper-pool"):
        with pytest.raises(MixiocError, match="--protocol: for a gymnasium task"):
            with_protocol(get_task(name), "pool")
