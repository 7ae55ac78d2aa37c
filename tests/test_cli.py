"""Smoke tests of every `mixioc` subcommand at tiny budgets, and of how the CLI refuses bad input:
one line `mixioc: error: ...` on stderr, exit status 2, no traceback, no output file touched."""

from __future__ import annotations

import csv
import json
import math
import shlex
import subprocess
import sys

import jax
import numpy as np
import pytest

import mixioc
from mixioc import cli
from mixioc.tasks import PENDULUM
from mixioc.tasks.pendulum import TEST_KEY


@pytest.fixture(scope="session", autouse=True)
def cli_environment(tmp_path_factory):
    """One cache folder for the whole session, so the pendulum expert is solved once (~5 s), and
    JAX's persistent cache left off so the tests do not change global JAX settings."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MIXIOC_CACHE", str(tmp_path_factory.mktemp("mixioc-cache")))
        patch.setenv(cli.NO_JAX_CACHE, "1")
        yield


@pytest.fixture
def small_demos(tmp_path):
    """A valid pendulum-shaped demonstration file made without the expert (for bad-input tests
    that fail before any fit)."""
    rng = np.random.default_rng(0)
    demos = mixioc.Demonstrations(rng.normal(size=(20, 2)), rng.normal(size=(20, 1)),
                                  np.arange(20) % 5 != 0,
                                  metadata={"task": "pendulum", "bounded": True})
    path = tmp_path / "small.npz"
    demos.save(path)
    return path


def run(capsys, *argv):
    """main(argv) -> (status, stdout, stderr)."""
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def assert_refused(status, err, *words):
    assert status == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mixioc: error:"), err
    for word in words:
        assert word in lines[0], lines[0]


def test_demos_fit_evaluate_round_trip(tmp_path, capsys):
    demos_path, model_path = tmp_path / "demos.npz", tmp_path / "model.npz"
    status, out, _ = run(capsys, "demos", "pendulum", "--pairs", 60, "--suboptimal-fraction",
                         0.1, "--seed", 3, "--out", demos_path)
    assert status == 0 and str(demos_path) in out
    demos = mixioc.Demonstrations.load(demos_path)
    # 60 pairs, round(60 * 0.1) = 6 of them sub-optimal.
    assert (demos.n, demos.n_optimal, demos.n_suboptimal) == (60, 54, 6)
    assert demos.metadata["seed"] == 3 and demos.metadata["bounded"] is True

    # Exactly the sweep's set for the cell (0.1, 60, seed 3).
    sweep_set = PENDULUM.demonstrations(PENDULUM.prepare(None), 0.1, 60, 3)
    np.testing.assert_array_equal(demos.states, sweep_set.states)
    np.testing.assert_array_equal(demos.optimal, sweep_set.optimal)

    status, out, err = run(capsys, "fit", demos_path, "--system", "pendulum", "--method",
                           "iocfdmq", "--out", model_path, "--set", "max_steps=200",
                           "--progress")
    assert status == 0 and "steps" in out and "seed 3" in out  # the seed recorded by `demos`
    assert "fit iocfdmq" in err and "200/200" in err  # the progress bar, on stderr
    model = mixioc.load(model_path)
    assert model.method == "iocfdmq" and model.config.max_steps == 200
    assert 0 < model.info["steps"] <= 200

    picture = tmp_path / "model.png"
    status, out, _ = run(capsys, "plot", model_path, "--out", picture)
    assert status == 0 and str(picture) in out and picture.stat().st_size > 10_000
    assert model.history is not None and len(model.history["loss"]) == 2  # 200 steps, chunks of 100

    status, out, _ = run(capsys, "evaluate", model_path, "--episodes", 10, "--json")
    assert status == 0
    report = json.loads(out)
    assert report["episodes"] == 10 and report["seed"] == TEST_KEY
    for value in (report["mean_return"], report["std_return"], report["normalized_score"]):
        assert math.isfinite(value)
    refs = report["references"]
    spread = refs["expert"]["mean"] - refs["random"]["mean"]
    expected = (report["mean_return"] - refs["random"]["mean"]) / spread
    assert report["normalized_score"] == pytest.approx(expected)
    assert refs["expert"]["mean"] > refs["random"]["mean"]

    status, out, _ = run(capsys, "evaluate", model_path, "--episodes", 10)
    assert status == 0 and "normalised score" in out
    written = tmp_path / "report.json"
    status, out, _ = run(capsys, "evaluate", model_path, "--episodes", 10, "--env", "pendulum",
                         "--json", written)
    assert status == 0 and json.loads(written.read_text())["mean_return"] == report[
        "mean_return"]
    assert_refused(*run(capsys, "evaluate", model_path, "--env", "pendulum-unbounded")[::2],
                   "fitted for pendulum")


def test_fit_starts_from_the_sweep_settings(small_demos, tmp_path, capsys, monkeypatch):
    chosen = (("iocfdmq", (("lambda_minus", 0.25), ("margin", 2.0))),)
    monkeypatch.setattr("mixioc.experiments.protocols.chosen_hyper",
                        lambda name, ablation=None, path=None: chosen)
    model_path = tmp_path / "model.npz"
    status, _, _ = run(capsys, "fit", small_demos, "--system", "pendulum", "--out", model_path,
                       "--set", "max_steps=100", "--set", "hidden=8,8")
    assert status == 0
    config = mixioc.load(model_path).config
    assert (config.lambda_minus, config.margin) == (0.25, 2.0)  # the sweep's choice
    assert (config.max_steps, config.hidden) == (100, (8, 8))  # then --set


def test_parse_settings_uses_field_types():
    settings = cli.parse_settings(["learning_rate=1e-3", "max_steps=50", "saturated=false",
                                   "hidden=32, 16", "activations=tanh,cosh"])
    assert settings == {"learning_rate": 0.001, "max_steps": 50, "saturated": False,
                        "hidden": (32, 16), "activations": ("tanh", "cosh")}
    assert isinstance(settings["max_steps"], int) and isinstance(settings["learning_rate"], float)
    for bad in ["max_steps=1.5", "saturated=maybe", "hidden=a,b", "max_steps"]:
        with pytest.raises(mixioc.MixiocError):
            cli.parse_settings([bad])


def test_seed_lists_take_ranges_and_refuse_nonsense():
    import argparse

    from mixioc.cli.common import seed_list

    assert seed_list("0-4") == (0, 1, 2, 3, 4)
    assert seed_list("0,2, 5-6") == (0, 2, 5, 6)
    for bad in ["", "a", "-1", "5-3", "0,0", "1-2,2", "1--3"]:
        with pytest.raises(argparse.ArgumentTypeError):
            seed_list(bad)


def test_reproduce_writes_results_and_resumes(tmp_path, capsys, monkeypatch):
    out = tmp_path / "sweep"
    argv = ["reproduce", "pendulum", "--out", out, "--n-pairs", 30, "--seeds", 0,
            "--methods", "iocfdmq,bc", "--suboptimal-fractions", 0.1, "--episodes", 5,
            "--max-steps", 100, "--no-progress"]
    status, printed, _ = run(capsys, *argv)
    assert status == 0
    results = out / "results.csv"
    for path in (results, out / "fig1_pendulum.png", out / "table.md"):
        assert path.is_file() and str(path) in printed
    assert "| method |" in printed
    with results.open(newline="") as stream:
        reader = csv.DictReader(stream)
        rows = list(reader)
    assert reader.fieldnames == ["method", "suboptimal_fraction", "n_pairs", "seed",
                                 "average_return", "normalized_score", "fit_seconds"]
    assert sorted((r["method"], r["suboptimal_fraction"]) for r in rows) == [
        ("bc", "0.00"), ("iocfdmq", "0.10")]
    assert all(math.isfinite(float(r["average_return"])) for r in rows)

    # Started again, every cell is already done: nothing is fit and results.csv is not rewritten.
    before, stamp = results.read_bytes(), results.stat().st_mtime_ns

    def no_refit(*args, **kwargs):
        raise AssertionError("a finished cell was fit again")

    monkeypatch.setattr("mixioc.experiments.sweep.run_block", no_refit)
    status, _, _ = run(capsys, *argv)
    assert status == 0
    assert results.read_bytes() == before and results.stat().st_mtime_ns == stamp
    # The folder records the command of each start, which `mixioc report` replays.
    commands = [e["command"] for e in json.loads((out / "runs.json").read_text())]
    assert commands == [shlex.join(["mixioc", *map(str, argv)])] * 2

    # Other settings in the same folder are refused rather than mixed into its results.
    changed = [a if a != 5 else 6 for a in argv]
    assert_refused(*run(capsys, *changed)[::2], "other settings")


# --- bad input -----------------------------------------------------------------------------------


@pytest.fixture
def existing_output(tmp_path):
    path = tmp_path / "existing.npz"
    path.write_bytes(b"an earlier result")
    return path


def assert_untouched(path):
    assert path.read_bytes() == b"an earlier result"
    assert [p.name for p in path.parent.iterdir() if p.name.endswith(".tmp")] == []


def test_fit_refuses_a_missing_file(tmp_path, existing_output, capsys):
    status, _, err = run(capsys, "fit", tmp_path / "nope.npz", "--system", "pendulum", "--out",
                         existing_output)
    assert_refused(status, err, "does not exist")
    assert_untouched(existing_output)


def test_fit_refuses_a_truncated_file(small_demos, existing_output, capsys):
    data = small_demos.read_bytes()
    small_demos.write_bytes(data[: len(data) // 2])
    status, _, err = run(capsys, "fit", small_demos, "--system", "pendulum", "--out",
                         existing_output)
    assert_refused(status, err, "corrupt or truncated")
    assert_untouched(existing_output)


def test_fit_refuses_nan_in_a_demonstration_file(small_demos, existing_output, capsys):
    # Rewrite the file in its npz layout (header bytes kept) with one NaN state.
    with np.load(small_demos) as archive:
        arrays = {name: archive[name] for name in archive.files}
    arrays["states"][7, 1] = np.nan
    with small_demos.open("wb") as stream:
        np.savez(stream, **arrays)
    status, _, err = run(capsys, "fit", small_demos, "--system", "pendulum", "--out",
                         existing_output)
    assert_refused(status, err, "NaN", "row 7")
    assert_untouched(existing_output)


@pytest.mark.parametrize(("option", "value", "words"), [
    ("--method", "gail", ("unknown method", "iocfdmq")),
    ("--system", "cartpole", ("unknown system", "pendulum-unbounded")),
    ("--set", "no_such_field=1", ("unknown fit setting", "max_steps")),
    ("--set", "max_steps=many", ("max_steps",)),
    ("--set", "learning_rate=-1", ("learning_rate must be positive",)),
    ("--set", "joint_dynamics=true", ("joint_dynamics", "given, not learned")),
])
def test_fit_refuses_bad_options(small_demos, existing_output, capsys, option, value, words):
    argv = {"--system": "pendulum", "--method": "iocfdmq", option: value}
    flags = [item for pair in argv.items() for item in pair]
    status, _, err = run(capsys, "fit", small_demos, *flags, "--out", existing_output)
    assert_refused(status, err, *words)
    assert_untouched(existing_output)


def test_evaluate_refuses_a_file_that_is_not_a_model(small_demos, tmp_path, capsys):
    assert_refused(*run(capsys, "evaluate", small_demos)[::2], "not a model file")
    text = tmp_path / "notes.npz"
    text.write_text("not an archive")
    assert_refused(*run(capsys, "evaluate", text)[::2], "corrupt")
    assert_refused(*run(capsys, "evaluate", tmp_path / "nope.npz")[::2], "does not exist")


def test_evaluate_refuses_a_system_no_task_simulates(lq_problem, lq_demos, tmp_path, capsys,
                                                     monkeypatch):
    # A registered system that is not a pendulum: fit works on it, evaluate names the tasks.
    p = lq_problem
    monkeypatch.setitem(mixioc.SYSTEMS, "toy-linear", lambda: mixioc.linear_system(
        p["a"], p["b"], p["r"], p["tau"], name="toy-linear"))
    demos_path, model_path = tmp_path / "lq.npz", tmp_path / "lq-model.npz"
    mixioc.Demonstrations(lq_demos.states, lq_demos.controls, lq_demos.optimal).save(demos_path)
    status, _, _ = run(capsys, "fit", demos_path, "--system", "toy-linear", "--method", "bc",
                       "--out", model_path, "--set", "max_steps=100", "--set", "hidden=8,8")
    assert status == 0 and model_path.is_file()
    assert_refused(*run(capsys, "evaluate", model_path)[::2], "toy-linear", "pendulum")


def test_usage_errors_exit_2(capsys):
    for argv in (["demos", "pendulum", "--pairs", "0", "--suboptimal-fraction", "0.1", "--out",
                  "x.npz"],
                 ["demos", "pendulum", "--pairs", "10", "--suboptimal-fraction", "nan",
                  "--out", "x.npz"],
                 ["reproduce", "pendulum", "--n-pairs", "25,x"],
                 ["no-such-command"]):
        status, _, err = run(capsys, *argv)
        assert status == 2 and "Traceback" not in err and "error:" in err


def test_interrupt_exits_130_with_one_line(small_demos, tmp_path, capsys, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.fit, "fit", interrupted)
    status, _, err = run(capsys, "fit", small_demos, "--system", "pendulum", "--out",
                         tmp_path / "m.npz")
    assert status == 130 and len(err.strip().splitlines()) == 1
    assert "run the same command again" in err and not (tmp_path / "m.npz").exists()


def test_compilation_cache_goes_under_the_mixioc_cache(small_demos, tmp_path, capsys,
                                                       monkeypatch):
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    saved = {name: getattr(jax.config, name) for name in names}
    monkeypatch.delenv(cli.NO_JAX_CACHE)
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("MIXIOC_CACHE", str(tmp_path / "cache"))
    try:
        # A command that fails before compiling anything, so no program lands in the cache.
        run(capsys, "fit", small_demos, "--system", "cartpole", "--out", tmp_path / "m.npz")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "cache" / "jax")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.5
        # A cache the user put elsewhere through JAX's own variable stays there.
        jax.config.update(names[0], str(tmp_path / "theirs"))
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "theirs"))
        run(capsys, "fit", small_demos, "--system", "cartpole", "--out", tmp_path / "m.npz")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "theirs")
    finally:
        for name, value in saved.items():
            jax.config.update(name, value)


def test_help_of_every_command(capsys):
    for command in cli.COMMANDS:
        status, out, _ = run(capsys, command, "--help")
        assert status == 0 and f"mixioc {command}" in out and "default" in out


def test_console_entry_point():
    completed = subprocess.run([sys.executable, "-m", "mixioc.cli", "--help"],
                               capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr
    assert "reproduce" in completed.stdout

