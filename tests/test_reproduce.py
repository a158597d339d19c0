"""`gvsearch reproduce`: the paper's experiments and claims, on a coarse grid."""

import csv
from pathlib import Path

import pytest
from typer.testing import CliRunner

import gvsearch as gv
from gvsearch.cli import app
from gvsearch.paper import CASES, paper_scenario, reproduce

EXAMPLES = Path(__file__).parent.parent / "examples"


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("strategy", ["hsds", "hcds"])
def test_examples_hold_the_choices_reproduce_makes(case, strategy):
    on_disk = gv.load_scenario(EXAMPLES / f"paper_case{case}_{strategy}.toml")
    built = paper_scenario(case, strategy)
    skip = {"name", "description"}
    assert on_disk.resolved().model_dump(exclude=skip) == built.resolved().model_dump(exclude=skip)


def test_claims_are_measured_and_follow_the_parameters(tmp_path):
    a = reproduce(tmp_path / "a", cells=60)
    b = reproduce(tmp_path / "b", cells=40)
    assert len(a) == len(b) >= 20
    assert [c.id for c in a] == [c.id for c in b]
    # Different grids, different measurements: nothing is typed in.
    assert sum(x.measured != y.measured for x, y in zip(a, b)) >= len(a) // 2
    for name in (
        "claims.csv",
        "claims.md",
        "README.md",
        "betacases.png",
        "trajfig.png",
        "densfig.png",
        "sensor_range_fig.png",
        "dns_step_illustrate.png",
    ):
        assert (tmp_path / "a" / name).is_file()
    with (tmp_path / "a" / "claims.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["id"] for r in rows] == [c.id for c in a]
    assert {r["holds"] for r in rows} <= {"true", "false"}
    assert {r["kind"] for r in rows} == {"claim", "number", "illustration"}
    ids = {c.id for c in a}
    for needed in (
        "X.1.time",
        "X.1.searches",
        "X.1.paths",
        "IV.E.nested",
        "IV.E.split",
        "IV.E.straight",
        "X.1.smooth",
        "IX.1.distance",
        "X.1.hsds_steps",
        "X.1.hcds_steps",
        "IV.B.inactive",
    ):
        assert needed in ids
    readme = (tmp_path / "a" / "README.md").read_text()
    assert "tolerance" in readme and "gain 0.5" in readme


def test_paper_claims_hold_at_the_papers_resolution(tmp_path):
    claims = reproduce(tmp_path / "r", cells=100)
    failed = [c for c in claims if not c.holds and c.kind != "number"]
    assert not failed, failed
    # The paper's reported step counts are compared, and a difference says why.
    for c in claims:
        if c.kind == "number" and not c.holds:
            assert "differs:" in c.measured


def test_reproduce_command(tmp_path):
    r = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path / "r"), "--cells", "60", "-q"])
    assert r.exit_code in (0, 1), r.output
    assert "claims hold" in r.output
