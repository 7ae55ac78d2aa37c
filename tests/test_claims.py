"""The claims page and the README's headline table are generated from the committed runs: the
committed documents are what the generator makes, each verdict word follows its rule, a
changed row changes a verdict, and a malformed spec is refused in one line."""

import json
import shutil
from pathlib import Path

import pytest

from mixioc.cli import main
from mixioc.cli.report import config_of_command
from mixioc.core.errors import MixiocError
from mixioc.experiments import claims
from mixioc.experiments.claims import Cell, claim_verdict

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "results" / "data"


def test_the_committed_documents_are_what_their_data_give():
    runs = claims.Runs(DATA, config_of_command)  # each run read once, as `mixioc report` does
    stale = [str(document) for document in claims.DOCUMENTS
             if claims.fill_document(ROOT / document, DATA, config_of_command, check=True,
                                     runs=runs)]
    assert stale == [], "run `mixioc report` and commit these"


def _cell(low, high, seeds=10, run="a", protocol="t"):
    return Cell(run, protocol, "x − y", 100, seeds, (low + high) / 2, (low, high))


def test_each_expectation_reads_the_interval():
    assert _cell(0.01, 0.3).meets("ahead") and not _cell(-0.01, 0.3).meets("ahead")
    assert _cell(-0.3, -0.01).meets("behind") and not _cell(-0.3, 0.0).meets("behind")
    assert _cell(-0.05, 0.05).meets("level") and not _cell(-0.06, 0.0).meets("level")
    assert _cell(-0.05, 0.9).meets("not behind") and not _cell(-0.051, 0.9).meets("not behind")
    assert _cell(-0.9, 0.05).meets("not ahead") and not _cell(-0.9, 0.051).meets("not ahead")


def test_each_verdict_word_follows_its_rule():
    entry = {"method": "m", "baseline": "b", "n": [100]}
    claim = {"expect": "ahead", "evidence": [entry]}
    assert claim_verdict(claim, [[_cell(0.1, 0.2)]]) == "holds"
    assert claim_verdict({**claim, "qualification": "on one task"}, [[_cell(0.1, 0.2)]]
                         ) == "holds with a qualification: on one task"
    assert claim_verdict(claim, [[_cell(-0.1, 0.2)]]) == "does not reproduce"
    three = {"expect": "ahead", "evidence": [entry, {**entry, "n": [300]},
                                              {**entry, "n": [1000]}]}
    assert claim_verdict(three, [[_cell(0.1, 0.2)], [_cell(0.1, 0.2, run="c")],
                                 [_cell(-0.1, 0.2, run="b")]]) == (
        "holds with a qualification: at 2 of its 3 cells, the table's last column")
    # At half of the cells or fewer it does not reproduce, however many it holds at.
    assert claim_verdict(three, [[_cell(0.1, 0.2)], [_cell(-0.1, 0.2, run="c")],
                                 [_cell(-0.1, 0.2, run="b")]]) == (
        "does not reproduce (it holds at 1 of its 3 cells only, the table's last column)")
    # The same comparison in two runs of one task that disagree: not robust, either way.
    rerun = {"expect": "ahead", "evidence": [entry, dict(entry)]}
    for first, second in ((0.1, -0.1), (-0.1, 0.1)):
        assert claim_verdict(rerun, [[_cell(first, 0.2)], [_cell(second, 0.2, run="b")]]
                             ) == "not robust"
    # ... but two protocols that differ are a qualification, not a disagreement.
    assert claim_verdict(rerun, [[_cell(0.1, 0.2)], [_cell(-0.1, 0.2, run="b", protocol="u")]]
                         ).startswith("does not reproduce (it holds at 1 of its 2 cells")
    # Fewer than ten seeds carry no verdict: such an entry is left out, and alone it gives none.
    assert claim_verdict(claim, [[_cell(0.1, 0.2, seeds=5)]]).startswith("no verdict")
    assert claim_verdict(rerun, [[_cell(0.1, 0.2)], [_cell(-0.1, 0.2, seeds=5)]]) == "holds"


def _copy(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(DATA / "pendulum", data / "pendulum")
    spec = {"kind": "claims", "claims": [{
        "claim": "the 10% mix ahead of IOCfOD", "by": "paper", "expect": "ahead",
        "qualification": "on the pendulum only",
        "evidence": [{"run": "pendulum/fig1", "method": "iocfdmq", "share": 0.1,
                      "baseline": "iocfod", "n": [50]}]}]}
    (data / "claims.json").write_text(json.dumps(spec))
    document = tmp_path / "claims.md"
    document.write_text("# Claims\n\n<!-- generated claims -->\n<!-- end generated claims -->\n"
                        "\ntext after\n")
    return data, document, spec


def test_a_changed_row_changes_the_verdict(tmp_path):
    data, document, _ = _copy(tmp_path)
    assert claims.fill_document(document, data, config_of_command)
    text = document.read_text()
    assert ("**Verdict: holds with a qualification: on the pendulum only.**" in text
            and text.endswith("\ntext after\n"))
    assert not claims.fill_document(document, data, config_of_command, check=True)
    results = data / "pendulum" / "fig1" / "results.csv"
    lines = results.read_text().splitlines()
    head = lines[0].split(",")
    column = {name: i for i, name in enumerate(head)}
    changed = []
    for line in lines[1:]:
        fields = line.split(",")
        if (fields[column["method"]] == "iocfdmq" and fields[column["n_pairs"]] == "50"
                and float(fields[column["suboptimal_fraction"]]) == 0.1):
            fields[column["normalized_score"]] = "-2.0"  # every seed of the mix now fails
        changed.append(",".join(fields))
    results.write_text("\n".join([lines[0], *changed]) + "\n")
    assert claims.fill_document(document, data, config_of_command, check=True)
    claims.fill_document(document, data, config_of_command)
    text = document.read_text()
    # The claim's own qualification stays on the page whatever the verdict.
    assert "**Verdict: does not reproduce.**" in text
    assert "Beside the verdict: on the pendulum only." in text


def test_a_headline_table_holds_each_rows_means(tmp_path):
    data, document, _ = _copy(tmp_path)
    (data / "headline.json").write_text(json.dumps({
        "kind": "headline", "methods": ["iocfdmq", "bc"],
        "rows": [{"label": "pendulum", "run": "pendulum/fig1", "n": 1600,
                  "shares": {"iocfdmq": 0.05}}]}))
    document.write_text("<!-- generated headline -->\n<!-- end generated headline -->\n")
    claims.fill_document(document, data, config_of_command)
    summary = json.loads((data / "pendulum" / "fig1" / "summary.json").read_text())
    [line] = [ln for ln in summary["lines"] if ln["method"] == "bc"]
    [point] = [p for p in line["points"] if p["n_pairs"] == 1600]
    assert "| pendulum | " in document.read_text()
    assert f"{point['normalized']:.2f} [" in document.read_text()


def test_the_costs_table_lists_every_run_and_their_total(tmp_path):
    data, document, _ = _copy(tmp_path)
    (data / "costs.json").write_text('{"kind": "costs"}')
    document.write_text("<!-- generated costs -->\n<!-- end generated costs -->\n")
    claims.fill_document(document, data, config_of_command)
    text = document.read_text()
    folders = sorted(p for p in (data / "pendulum").iterdir() if (p / "sweep.json").is_file())
    total = 0.0
    for folder in folders:
        [record] = json.loads((folder / "runs.json").read_text())
        total += (round(record["prepare_seconds"] / 60, 1)
                  + round(record["sweep_seconds"] / 60, 1))
        assert f"| pendulum/{folder.name} | `{record['command']}` | 10 |" in text
    assert f"{len(folders)} runs, {total:.0f} minutes" in text


@pytest.mark.parametrize("change, message", [
    (lambda s: s.update(kind="other"), "'kind' must be one of"),
    (lambda s: s["claims"][0].update(expect="better"), "expect must be one of"),
    (lambda s: s["claims"][0]["evidence"][0].pop("baseline"), "needs 'baseline'"),
    (lambda s: s["claims"][0]["evidence"][0].update(run="pendulum/none"), "does not exist"),
    (lambda s: s["claims"][0]["evidence"][0].update(n=[7]), "no paired cell at N = 7"),
    (lambda s: s["claims"][0]["evidence"][0].update(share="ten"), "share must be a number"),
    (lambda s: s["claims"][0]["evidence"][0].pop("share"), "name the share"),
])
def test_a_malformed_spec_is_refused_in_one_line(tmp_path, change, message, capsys):
    data, document, spec = _copy(tmp_path)
    change(spec)
    (data / "claims.json").write_text(json.dumps(spec))
    with pytest.raises(MixiocError, match=message):
        claims.fill_document(document, data, config_of_command)
    assert main(["report", "--data", str(data), "--pages", str(tmp_path / "pages"),
                 "--figures", str(tmp_path / "figures"), "--documents", str(document)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a_document_without_a_region_is_refused(tmp_path):
    data, document, _ = _copy(tmp_path)
    document.write_text("# nothing generated here\n")
    with pytest.raises(MixiocError, match="has no generated region"):
        claims.fill_document(document, data, config_of_command)


def test_a_dynamics_entry_reads_the_paired_dynamics_error():
    runs = claims.Runs(DATA, config_of_command)
    entry = {"run": "user-mixes/walker2d-mixed", "dynamics": "optimal", "share": 0.5,
             "n": [300, 3000]}
    cells = claims.evidence_cells(entry, runs, "test")
    [line] = [ln for ln in runs(entry["run"]).summary["paired_dynamics"]
              if ln["test"] == "optimal" and ln["suboptimal_fraction"] == 0.5]
    by_n = {p["n_pairs"]: p for p in line["points"]}
    assert [(c.n, c.mean, c.ci) for c in cells] == [
        (n, by_n[n]["mean"], tuple(by_n[n]["ci"])) for n in (300, 3000)]
    with pytest.raises(MixiocError, match="no dynamics error of the 20% mix"):
        claims.evidence_cells({**entry, "share": 0.2}, runs, "test")
