"""The results pages are generated from the committed run folders: the committed pages are
what the generator makes, the tables it recomputes are the runs' own, a changed row changes
the page, and its statistics are the textbook ones."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mixioc.cli import main
from mixioc.cli.report import config_of_command
from mixioc.core.errors import MixiocError
from mixioc.experiments import pages
from mixioc.experiments.paired import (
    improvement_ci,
    interquartile_mean,
    iqm_ci,
    performance_profile,
    probability_of_improvement,
    stratified_iqm_ci,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "results" / "data"


def _runs():
    return sorted(folder for page in DATA.iterdir() if (page / pages.TEMPLATE).is_file()
                  for folder in page.iterdir() if (folder / "sweep.json").is_file())


def test_the_committed_pages_are_what_their_data_give():
    stale = pages.build_pages(DATA, ROOT / "docs" / "results", config_of_command, check=True)
    assert stale == [], "run `mixioc report` and commit the pages"


@pytest.mark.parametrize("folder", _runs(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_each_run_recomputed_from_its_rows_gives_its_own_table(folder):
    run = pages.read_run(folder, config_of_command)
    assert run.current, f"{folder}: its command gives other settings on this code"
    from mixioc.experiments.report import markdown_table

    assert markdown_table(run.summary) == (folder / "table.md").read_text()


def test_a_changed_row_changes_the_page(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(DATA / "field", data / "field")
    page = tmp_path / "pages"
    [written] = pages.build_pages(data, page, config_of_command)
    assert pages.build_pages(data, page, config_of_command, check=True) == []
    returns = data / "field" / "hopper-pool" / "returns.csv"
    lines = returns.read_text().splitlines()
    fields = lines[1].split(",")
    fields[5] = "0.9999"  # one seed's normalised score
    returns.write_text("\n".join([lines[0], ",".join(fields), *lines[2:]]) + "\n")
    assert pages.build_pages(data, page, config_of_command, check=True) == [written]
    # A command whose settings the code no longer gives is marked stale on the page.
    meta = data / "field" / "hopper-pool" / "meta.json"
    record = json.loads(meta.read_text())
    meta.write_text(json.dumps({**record, "command": record["command"] + " --episodes 9"}))
    assert "**Stale:**" in pages.render_page(data / "field", config_of_command)


def test_a_run_folder_without_meta_is_described_by_its_sweeps_record(tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(DATA / "field" / "hopper-pool", folder)
    command = json.loads((folder / "meta.json").read_text())["command"]
    (folder / "meta.json").unlink()
    with pytest.raises(MixiocError, match="records no run"):
        pages.run_record(folder)
    start = {"command": command, "commit": "abc1234", "uncommitted_library_changes": False,
             "cpu": "AMD EPYC", "started": "2026-12-24 08:00:00 UTC",
             "finished": "2026-12-24 08:30:00 UTC", "prepare_seconds": 60.0,
             "sweep_seconds": 1200.0, "fits": 100}
    resumed = {**start, "commit": "def5678", "uncommitted_library_changes": True,
               "cpu_vector_extensions": ["avx2", "avx512f"],
               "started": "2026-12-24 09:00:00 UTC", "finished": "2026-12-24 09:10:00 UTC",
               "prepare_seconds": 6.0, "sweep_seconds": 600.0, "fits": 80}
    (folder / "runs.json").write_text(json.dumps([start, resumed]))
    record = pages.run_record(folder)
    assert record["command"] == command
    assert record["cpu"] == "AMD EPYC and AMD EPYC (avx2, avx512f)"  # another CPU resumed it
    assert record["commit"] == "abc1234, def5678 with uncommitted library changes"
    assert record["date"] == "2026-12-24 08:00:00 UTC to 2026-12-24 09:10:00 UTC"
    assert record["wall_minutes"] == {"pools": 1.1, "sweep": 30.0}  # 66 s, 1800 s
    assert "2 starts" in record["note"]
    (folder / "runs.json").write_text(json.dumps([{**start, "command": None}]))
    with pytest.raises(MixiocError, match="names no command"):
        pages.run_record(folder)


def test_the_statistics_are_the_textbook_ones():
    # IQM of 0..7: a quarter trimmed off each end leaves 2, 3, 4, 5; mean 3.5.
    assert interquartile_mean(np.arange(8.0)) == 3.5
    # P(X > Y) over the 2 x 2 pairs of (1, 3) and (2, 3): 3 > 2 counts 1, 3 = 3 counts 1/2,
    # 1 < 2 and 1 < 3 count 0; (1 + 0.5) / 4.
    assert probability_of_improvement([1.0, 3.0], [2.0, 3.0]) == 0.375
    values = np.random.default_rng(0).normal(size=10)
    low, high = iqm_ci(values)
    assert low < interquartile_mean(values) < high
    low, high = improvement_ci(values + 1.0, values)
    assert 0.5 < low <= high <= 1.0  # shifted up: ahead in most pairs, whatever the resample
    # Resampled in pairs, a method against itself ties in every resample; resampled apart,
    # the two sides' resamples would differ and the interval would widen.
    assert improvement_ci(values, values) == (0.5, 0.5)
    # Too few seeds: no interval, even where the values all agree.
    for few in (values[:3], np.zeros(3)):
        assert np.isnan(iqm_ci(few)[0]) and np.isnan(improvement_ci(few, few + 1)[0])
    assert [pages.verdict({"ci": ci}) for ci in
            ([0.01, 0.2], [-0.2, -0.1], [0.004, 0.04], [-0.02, 0.03], [-0.1, 0.2],
             [np.nan, np.nan])] == [
        "ahead", "behind", "ahead, by less than 0.05", "level", "none", "too few seeds"]


def test_the_aggregate_statistics_over_runs_are_rliables():
    # The profile: the share of scores above each tau, strictly above.
    assert list(performance_profile([0.0, 0.5, 1.0, 1.0], [-1.0, 0.0, 0.5, 1.0])) == [
        1.0, 0.75, 0.5, 0.0]
    rng = np.random.default_rng(1)
    a, b = rng.normal(0.2, 0.1, 10), rng.normal(0.8, 0.1, 10)
    low, high = stratified_iqm_ci([a, b])
    assert low < interquartile_mean(np.concatenate([a, b])) < high
    # Stratified: each task keeps its own seeds' count in every resample, so two tasks far
    # apart never collapse onto one: the interval stays between them, narrower than a
    # bootstrap of the pooled scores that ignores which task each came from.
    pooled = iqm_ci(np.concatenate([a, b]))
    assert 0.2 < low and high < 0.8 and high - low < pooled[1] - pooled[0]
    assert stratified_iqm_ci([a, b]) == (low, high)  # seeded: the same every time
    assert np.isnan(stratified_iqm_ci([a, b[:3]])[0])


def test_a_profile_line_aggregates_its_runs(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(DATA / "field", data / "field")
    names = ["hopper-noisy-expert", "walker2d-noisy-expert"]
    (data / "field" / pages.TEMPLATE).write_text(
        "# p\n\n<!-- run hopper-noisy-expert -->\n\n<!-- profile 10 " + " ".join(names)
        + " -->\n")
    text = pages.render_page(data / "field", config_of_command, tmp_path / "figures")
    assert (tmp_path / "figures" / "field" / "profiles" / "profile-10.png").stat().st_size
    scores = []
    for name in names:
        rows = pages.read_run(data / "field" / name, config_of_command).rows
        scores.append([float(r["normalized_score"]) for r in rows
                       if r["method"] == "dwbc" and r["n_pairs"] == "10"])
    iqm = float(interquartile_mean([s for v in scores for s in v]))
    [line] = [ln for ln in text.splitlines() if ln.startswith("| DWBC | 2 x 10 |")]
    assert f"| {iqm:.2f} " in line
    with pytest.raises(MixiocError, match="has no iocfdmq cell at N = 7"):
        pages.profile_block(data / "field", 7, names, config_of_command, None, ".")


def test_bad_folders_are_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(MixiocError, match="holds no page"):
        pages.build_pages(tmp_path, tmp_path, config_of_command)
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / pages.TEMPLATE).write_text("# a page\n\n<!-- run missing -->\n")
    with pytest.raises(MixiocError, match="not a run folder: it lacks sweep.json"):
        pages.build_pages(tmp_path, tmp_path, config_of_command)
    (tmp_path / "p" / pages.TEMPLATE).write_text("# a page without runs\n")
    with pytest.raises(MixiocError, match="names no run"):
        pages.build_pages(tmp_path, tmp_path, config_of_command)
    with pytest.raises(MixiocError, match="must be a `mixioc reproduce`"):
        config_of_command("mixioc fit a.npz")
    with pytest.raises(MixiocError, match="does not parse"):
        config_of_command("mixioc reproduce hopper --seeds x")
    run = tmp_path / "p" / "broken"
    shutil.copytree(DATA / "field" / "hopper-pool", run)
    (run / "returns.csv").write_text("method,seed\nbc,0\n")  # a table without its columns
    with pytest.raises(MixiocError, match="malformed record or table"):
        pages.read_run(run, config_of_command)
    assert main(["report", "--data", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert "is not a folder" in err and err.count("\n") == 1


def test_report_check_from_the_command_line(tmp_path, capsys):
    shutil.copytree(DATA / "field", tmp_path / "data" / "field")
    argv = ["report", "--data", str(tmp_path / "data"), "--pages", str(tmp_path / "pages"),
            "--figures", str(tmp_path / "figures"), "--documents"]
    assert main(argv + ["--check"]) == 1  # no page written yet
    assert main(argv) == 0
    figure = tmp_path / "figures" / "field" / "hopper-pool" / "returns_hopper-pool.png"
    assert figure.stat().st_size > 0
    assert main(argv + ["--check"]) == 0
