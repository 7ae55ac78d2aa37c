"""The pendulum sweep: its cells, its files, resuming and determinism, at tiny budgets."""

import csv
import dataclasses
import os
import signal
import subprocess
import sys
import time

import pytest

import mixioc
from mixioc.experiments import pendulum as sweep


def _tiny(**changes):
    config = sweep.SweepConfig(n_pairs=(30, 40), seeds=(0, 1), suboptimal_fractions=(0.1,),
                               episodes=4, expert_grid=51,
                               fit=mixioc.FitConfig(max_steps=100, check_every=50))
    return dataclasses.replace(config, **changes)


def _rows(path):
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def _without_timing(rows):
    return [{k: v for k, v in r.items() if k != "fit_seconds"} for r in rows]


def test_groups_cover_every_cell_once():
    config = sweep.default_config()
    covered = [(m, f, n) for n, _, cells in sweep.groups(config) for m, f in cells]
    assert sorted(covered) == sorted(config.cells())
    # 3 mixes x (iocfdmq, label-blind) + iocfod + kernel + bc, for each of 7 N
    assert len(config.cells()) == 9 * 7


def test_tiny_sweep_writes_its_files_and_resumes(tmp_path, monkeypatch):
    config = _tiny()
    summary = sweep.run_sweep(config, tmp_path, progress=False)
    rows = _rows(tmp_path / "results.csv")
    assert list(rows[0]) == list(sweep.COLUMNS)
    assert len(rows) == len(config.cells()) * len(config.seeds)
    for name in ("fig1_pendulum.png", "table.md", "summary.json", "sweep.json"):
        assert (tmp_path / name).stat().st_size > 0
    assert "IOCfDMQ 90/10" in (tmp_path / "table.md").read_text()
    assert summary["references"]["expert"]["mean"] > summary["references"]["random"]["mean"]

    def refuse(*args, **kwargs):
        raise AssertionError("a finished cell was fitted again")

    monkeypatch.setattr(sweep, "evaluate_group", refuse)
    sweep.run_sweep(config, tmp_path, progress=False)
    assert _rows(tmp_path / "results.csv") == rows


def test_sweep_refuses_a_folder_of_another_configuration(tmp_path):
    sweep.run_sweep(_tiny(n_pairs=(30,), methods=("bc",)), tmp_path, progress=False)
    with pytest.raises(mixioc.MixiocError, match="other settings"):
        sweep.run_sweep(_tiny(n_pairs=(30,), methods=("iocfod",)), tmp_path, progress=False)


_CHILD = """
import dataclasses, sys, mixioc
from mixioc.experiments import pendulum as sweep
config = sweep.SweepConfig(n_pairs=(30, 40, 50), seeds=(0,), suboptimal_fractions=(0.1,),
                           episodes=4, expert_grid=51, methods=("iocfdmq", "iocfod", "bc"),
                           fit=mixioc.FitConfig(max_steps=100, check_every=50))
sweep.run_sweep(config, sys.argv[1], progress=False)
"""


@pytest.mark.slow
def test_sweep_killed_mid_way_resumes_to_the_same_table(tmp_path):
    env = dict(os.environ, MIXIOC_CACHE=str(tmp_path / "cache"))
    killed = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, "-c", _CHILD, str(killed)], env=env)
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None:
        if (killed / "results.csv").exists() and len(_rows(killed / "results.csv")) >= 1:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    partial = _rows(killed / "results.csv")
    assert 0 < len(partial) < 9, len(partial)  # killed after some cells, before all
    subprocess.run([sys.executable, "-c", _CHILD, str(killed)], env=env, check=True)
    whole = tmp_path / "whole"
    subprocess.run([sys.executable, "-c", _CHILD, str(whole)], env=env, check=True)
    resumed, uninterrupted = _rows(killed / "results.csv"), _rows(whole / "results.csv")
    assert len(resumed) == 9
    # Same seed, same machine: every measured figure is bit-identical; only wall time differs.
    assert _without_timing(resumed) == _without_timing(uninterrupted)
    assert not list(killed.glob(".*.tmp"))


def _tiny_default(bounded=True, ablation=None):
    config = _tiny(bounded=bounded)
    return dataclasses.replace(config, methods=sweep.ABLATIONS[ablation][0]) if ablation else config


def test_search_runs_every_method_and_records_choices(tmp_path, monkeypatch):
    grids = {"iocfod": [{"learning_rate": 1e-3}, {"learning_rate": 3e-3}],
             "iocfdmq": [{"lambda_minus": 0.1}, {"lambda_minus": 1.0}],
             "label-blind": [{"learning_rate": 3e-3}],
             "bc": [{"learning_rate": 3e-3}],
             "iocfod-kernel": [{"kernel_width": 0.5}, {"kernel_width": 1.0}]}
    monkeypatch.setattr(sweep, "SEARCH_GRIDS", grids)
    monkeypatch.setattr(sweep, "default_config", _tiny_default)
    path = tmp_path / "chosen.json"
    result = sweep.run_search(path=path, progress=False, n_pairs=(30,), seeds=(5,), episodes=3)
    assert set(result["chosen"]) == set(grids)
    # IOCfDMQ searches on top of IOCfOD's choice (same network and optimiser)
    assert result["chosen"]["iocfdmq"]["learning_rate"] == result["chosen"]["iocfod"][
        "learning_rate"]
    assert len(result["table"]) == sum(len(g) for g in grids.values())
    recorded = __import__("json").loads(path.read_text())
    assert recorded["bounded"]["chosen"] == result["chosen"]

    # Under an ablation: only its methods, its settings fixed under every point (so the scores
    # change) but never recorded as choices, and kept apart from the main search.
    boxed = sweep.run_search(path=path, progress=False, ablation="box-normaliser",
                             n_pairs=(30,), seeds=(5,), episodes=3)
    assert set(boxed["chosen"]) == {"iocfod", "iocfdmq"}
    assert all("state_box" not in row for row in boxed["table"])
    plain = [r["validation_return"] for r in result["table"] if r["method"] == "iocfod"]
    assert [r["validation_return"] for r in boxed["table"] if r["method"] == "iocfod"] != plain
    recorded = __import__("json").loads(path.read_text())
    assert recorded["bounded/box-normaliser"]["chosen"] == boxed["chosen"]
    assert recorded["bounded"]["chosen"] == result["chosen"]
    # An ablation without IOCfOD builds IOCfDMQ on the main search's IOCfOD choice.
    main = dict(dict(sweep.chosen_hyper(True))["iocfod"])
    hinge = sweep.run_search(path=path, progress=False, ablation="no-hinge", n_pairs=(30,),
                             seeds=(5,), episodes=3)
    assert set(hinge["chosen"]) == {"iocfdmq"}
    assert {k: hinge["chosen"]["iocfdmq"][k] for k in main} == main


def test_ablations_run_only_their_methods_with_only_their_settings_changed():
    base = sweep.default_config()
    for name, (methods, changed) in sweep.ABLATIONS.items():
        config = sweep.default_config(ablation=name)
        assert config.methods == methods
        own = dict(sweep.chosen_hyper(True, name))  # the ablation's own search, if recorded
        for method in methods:
            settings = dict(own.get(method, dict(base.hyper).get(method, ())))
            expected = base.fit.replace(**settings).replace(**changed)
            assert config.fit_config(method) == expected, (name, method)
        assert config.digest() != base.digest()
    with pytest.raises(mixioc.MixiocError, match="unknown ablation"):
        sweep.default_config(ablation="no-such-thing")
