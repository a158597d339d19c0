"""The command line end to end through typer's CliRunner."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import gvsearch as gv
from gvsearch.cli import app

EXAMPLE_DIR = Path(__file__).parent.parent / "examples"
EXAMPLES = sorted(EXAMPLE_DIR.glob("*.toml"))
runner = CliRunner()


def coarse(path: Path, tmp_path: Path) -> Path:
    """The example on a coarser grid with a shorter horizon, so the suite stays quick."""
    text = path.read_text()
    text = text.replace("cells = [200, 200]", "cells = [50, 50]")
    text = text.replace("cells = [60, 60, 30]", "cells = [20, 20, 10]")
    text = text.replace("max_time = 500", "max_time = 80").replace(
        "max_time = 300", "max_time = 60"
    )
    out = tmp_path / path.name
    out.write_text(text)
    return out


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.stem)
def test_run_writes_every_output(example, tmp_path):
    scen = coarse(example, tmp_path)
    out = tmp_path / "out"
    r = runner.invoke(app, ["run", str(scen), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    assert f"Results in {out}/" in r.stdout  # --quiet keeps the summary line, on stdout
    names = {p.name for p in out.iterdir()}
    assert {
        "summary.json",
        "trajectories.csv",
        "uncertainty.csv",
        "result.nc",
        "scenario.toml",
        "trajectories.png",
        "uncertainty.png",
    } <= names
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "strategy",
        "time_steps",
        "n_searches",
        "final_mean_uncertainty",
        "time_to_target",
        "searches_to_target",
        "path_length",
    ):
        assert key in summary
    with (out / "trajectories.csv").open() as fh:
        rows = list(csv.reader(fh))
    ndim = gv.load_scenario(scen).grid().ndim
    assert rows[0] == ["time", "agent", "x", "y", *(["z"] if ndim == 3 else []), "searched"]
    assert len(rows) - 1 == (summary["time_steps"] + 1) * summary["n_agents"]
    with (out / "uncertainty.csv").open() as fh:
        urows = list(csv.reader(fh))
    assert urows[0] == ["time", "mean_uncertainty", "searched", "pos"]
    assert float(urows[-1][1]) == pytest.approx(summary["final_mean_uncertainty"])
    # The resolved scenario reproduces the run.
    again = gv.run(gv.load_scenario(out / "scenario.toml"))
    assert again.summary() == gv.SearchResult.load(out / "result.nc").summary()
    if ndim == 2:
        assert {"partition.png", "phi.png"} <= names


BAD = {
    "k out of range": (("k = 0.8, alpha = 0.6", "k = 1.2, alpha = 0.6"), "sensor.k"),
    "unknown key": (("[control]", "[control]\ngian = 3"), "control.gian: unknown key"),
    "wrong type": (("max_time = 500", 'max_time = "long"'), "strategy.max_time"),
    "outside": (("position = [1.0, 1.0]", "position = [-1.0, 1.0]"), "lies outside"),
    "density shape": (
        ('kind = "uniform"\nvalue = 1.0', 'kind = "file"\npath = "d.npy"'),
        "domain.cells is (200, 200)",
    ),
    "density missing": (
        ('kind = "uniform"\nvalue = 1.0', 'kind = "file"\npath = "no.npy"'),
        "density.path: file not found",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_exits_nonzero_and_writes_nothing(case, tmp_path):
    import numpy as np

    (old, new), needle = BAD[case]
    text = (Path(__file__).parent.parent / "examples/paper_case1_hsds.toml").read_text()
    assert old in text
    np.save(tmp_path / "d.npy", np.ones((3, 3)))
    scen = tmp_path / "bad.toml"
    scen.write_text(text.replace(old, new, 1))
    out = tmp_path / "out"
    r = runner.invoke(app, ["run", str(scen), "--out", str(out)])
    assert r.exit_code == 2
    assert needle in r.output
    assert "Traceback" not in r.output
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "d.npy"]
    v = runner.invoke(app, ["validate", str(scen)])
    assert v.exit_code == 2 and needle in v.output


def test_missing_scenario_file(tmp_path):
    r = runner.invoke(app, ["run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "scenario file not found" in r.output


def test_existing_output_is_kept_unless_overwrite(tmp_path):
    scen = coarse(EXAMPLES[0], tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    for extra in ([], ["--overwrite"]):
        r = runner.invoke(app, ["run", str(scen), "--out", str(out), "-q", *extra])
        assert r.exit_code == 1 and "did not write" in r.output
    assert [p.name for p in out.iterdir()] == ["precious.txt"]
    (out / "precious.txt").unlink()
    r = runner.invoke(app, ["run", str(scen), "--out", str(out), "-q"])
    assert r.exit_code == 0
    (out / "notes.md").write_text("my notes on this run")
    r = runner.invoke(app, ["run", str(scen), "--out", str(out), "-q", "--no-figures"])
    assert r.exit_code == 1 and "--overwrite" in r.output
    assert (out / "trajectories.png").exists()
    r = runner.invoke(
        app, ["run", str(scen), "--out", str(out), "-q", "--overwrite", "--no-figures"]
    )
    assert r.exit_code == 0
    assert (out / "notes.md").read_text() == "my notes on this run"
    assert (out / "summary.json").exists()
    assert not any(p.suffix == ".png" for p in out.iterdir())


@pytest.mark.parametrize(
    ("flags", "drawn"), [((), False), (("--figures",), True), (("--no-figures",), False)]
)
def test_figures_flag_overrides_the_scenarios_output_setting(tmp_path, flags, drawn):
    scen = coarse(EXAMPLE_DIR / "paper_case1_hcds.toml", tmp_path)
    scen.write_text(scen.read_text() + "\n[output]\nfigures = false\n")
    out = tmp_path / "out"
    r = runner.invoke(app, ["run", str(scen), "--out", str(out), "-q", *flags])
    assert r.exit_code == 0, r.output
    assert (out / "summary.json").is_file()
    assert any(p.suffix == ".png" for p in out.iterdir()) == drawn


@pytest.mark.parametrize("out", [".", "..", "$PWD", "file", "dangling"])
def test_unusable_out_is_refused_before_any_work(tmp_path, monkeypatch, out):
    scen = coarse(EXAMPLES[0], tmp_path)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file").write_text("x")
    (tmp_path / "dangling").symlink_to(tmp_path / "gone")
    before = sorted(p.name for p in tmp_path.iterdir())
    target = str(tmp_path) if out == "$PWD" else out
    r = runner.invoke(app, ["run", str(scen), "--out", target, "-q", "--overwrite"])
    assert r.exit_code == 1, r.output
    assert r.output.startswith("error: --out") and "Traceback" not in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert scen.exists()


def test_validate_and_plot(tmp_path):
    scen = coarse(EXAMPLES[0], tmp_path)
    r = runner.invoke(app, ["validate", str(scen)])
    assert r.exit_code == 0 and "valid" in r.output
    out = tmp_path / "out"
    runner.invoke(app, ["run", str(scen), "--out", str(out), "-q", "--no-figures"])
    r = runner.invoke(app, ["plot", str(out)])
    assert r.exit_code == 0
    assert (out / "trajectories.png").stat().st_size > 1000


def test_help_describes_every_command():
    r = runner.invoke(app, ["--help"])
    assert r.exit_code == 0
    for cmd in ("run", "validate", "plot"):
        assert cmd in r.output
        h = runner.invoke(app, [cmd, "--help"])
        assert h.exit_code == 0 and "Usage" in h.output


def test_version_directory_and_sweep_validation(tmp_path):
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"gvsearch {gv.__version__}"
    r = runner.invoke(app, ["validate", str(EXAMPLE_DIR / "sweeps" / "strategies.toml")])
    assert r.exit_code == 0 and "valid sweep — 80 runs" in r.output
    r = runner.invoke(app, ["run", str(EXAMPLE_DIR), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "is a directory" in r.output
    assert not (tmp_path / "o").exists()


def test_unknown_keys_get_a_suggestion(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (EXAMPLE_DIR / "paper_case1_hcds.toml").read_text().replace("gain =", "gian =")
    bad.write_text(text)
    r = CliRunner().invoke(app, ["validate", str(bad)])
    assert r.exit_code == 2 and "control.gian: unknown key (did you mean `gain`?)" in r.output


HOSTILE = {
    "upper = [1e308, 10.0]": "domain: the box from [0.0, 0.0] to [1e+308, 10.0] is too large",
    "upper = [1e-320, 10.0]": "is too small for (20, 20) cells",
    "dt = 5e-324": "strategy: max_time / dt",
    "max_time = inf": "strategy.max_time: Input should be a finite number",
    "radius = 1e308": "agents.radius: radius must be at most 1e+150",
}


@pytest.mark.parametrize("change", list(HOSTILE))
def test_validate_and_run_refuse_the_same_numbers_alike(tmp_path, change):
    key, value = (s.strip() for s in change.split("="))
    domain = {"lower": "[0.0, 0.0]", "upper": "[10.0, 10.0]", "cells": "[20, 20]"}
    strategy = {"name": '"hsds"', "max_time": "20"}
    agents = {"count": "2", "positions": "[[0.0, 1.0], [0.0, 2.0]]"}
    table = domain if key == "upper" else strategy if key in ("dt", "max_time") else agents
    table[key] = value

    def inline(t):
        return "{ " + ", ".join(f"{k} = {v}" for k, v in t.items()) + " }"

    scen = tmp_path / "s.toml"
    scen.write_text(
        f"domain = {inline(domain)}\nagents = {inline(agents)}\nstrategy = {inline(strategy)}\n"
    )
    v = runner.invoke(app, ["validate", str(scen)])
    r = runner.invoke(app, ["run", str(scen), "--out", str(tmp_path / "o"), "-q"])
    for res in (v, r):
        assert res.exit_code == 2, res.output
        assert HOSTILE[change] in " ".join(res.output.split()) and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def _saved_run(tmp_path):
    grid = gv.Grid.square(10.0, 20)
    res = gv.simulate(
        grid,
        [[1.0, 1.0], [8.0, 8.0]],
        [gv.GaussianSensor(0.8, 0.1)] * 2,
        grid.uniform(),
        strategy="hsds",
        max_time=4,
    )
    out = tmp_path / "run"
    out.mkdir()
    res.save(out / "result.nc")
    return res, out


@pytest.mark.parametrize("damage", ["truncated", "junk", "agents", "grid", "other"])
@pytest.mark.parametrize("command", ["plot", "animate"])
def test_plot_and_animate_refuse_a_crafted_record(tmp_path, damage, command):
    res, out = _saved_run(tmp_path)
    nc = out / "result.nc"
    ds = res.to_dataset()
    if damage == "truncated":
        nc.write_bytes(nc.read_bytes()[: nc.stat().st_size // 2])
    elif damage == "junk":
        nc.write_bytes(b"not netCDF")
    elif damage == "agents":
        ds.isel(agent=[0]).to_netcdf(nc, engine="h5netcdf")
    elif damage == "grid":
        ds.attrs["grid_shape"] = [5, 5]
        ds.to_netcdf(nc, engine="h5netcdf")
    else:
        ds[["mass"]].drop_attrs().to_netcdf(nc, engine="h5netcdf")
    r = runner.invoke(app, [command, str(out)])
    assert r.exit_code == 1, r.output
    assert "cannot read" in r.output and "as a gvsearch result" in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    assert sorted(p.name for p in out.iterdir()) == ["result.nc"]


def test_a_custom_sensor_run_plots_from_python_and_says_so_on_the_command_line(tmp_path):
    grid = gv.Grid.square(10.0, 20)
    custom = gv.CustomSensor(
        lambda r2: 0.8 * np.exp(-0.1 * r2), lambda r2: -0.08 * np.exp(-0.1 * r2)
    )
    with pytest.warns(UserWarning):
        res = gv.simulate(
            grid, [[1.0, 1.0]], [custom], grid.uniform(), strategy="hsds", max_time=3
        )
    out = tmp_path / "run"
    res.save(out / "result.nc")
    r = runner.invoke(app, ["plot", str(out)])
    assert r.exit_code == 1 and "custom" in r.output and "sensors=" in r.output
    back = gv.SearchResult.load(out / "result.nc", sensors=[custom])
    assert back.plot_trajectories().figure is not None


def test_figures_drawn_later_are_replaced_by_overwrite(tmp_path):
    scen = coarse(EXAMPLES[0], tmp_path)
    out = tmp_path / "out"
    assert (
        runner.invoke(app, ["run", str(scen), "--out", str(out), "-q", "--no-figures"]).exit_code
        == 0
    )
    assert runner.invoke(app, ["plot", str(out)]).exit_code == 0
    (out / "notes.md").write_text("mine")
    r = runner.invoke(app, ["run", str(scen), "--out", str(out), "-q", "--overwrite"])
    assert r.exit_code == 0, r.output
    assert (out / "trajectories.png").is_file() and (out / "notes.md").read_text() == "mine"


def test_the_users_warning_filters_still_apply_on_the_command_line(monkeypatch, capsys):
    """``gvsearch run`` and ``sweep`` print warnings as one line, and ``-W ignore`` or
    ``PYTHONWARNINGS=error`` still silence them or make them errors."""
    import sys
    import warnings

    from gvsearch.cli._app import _warnings_to_stderr

    monkeypatch.setattr(sys, "warnoptions", ["ignore"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # what -W ignore installs
        with _warnings_to_stderr():
            warnings.warn("hidden", UserWarning, stacklevel=1)
    assert "hidden" not in capsys.readouterr().err
    monkeypatch.setattr(sys, "warnoptions", ["error"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with _warnings_to_stderr(), pytest.raises(UserWarning, match="raised"):
            warnings.warn("raised", UserWarning, stacklevel=1)
    monkeypatch.setattr(sys, "warnoptions", [])
    with _warnings_to_stderr():
        warnings.warn("shown", UserWarning, stacklevel=1)
    assert "warning: shown" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "greedy"),
    [
        (["s.toml", "--out", "o"], True),
        (["s.toml", "--strategies", "hsds,hcds", "--out", "o"], False),
        (["s.toml", "--strategies=lawnmower,greedy"], True),
        (["--strategies", "greedy", "s.toml"], True),
    ],
)
def test_compare_compiles_the_moves_kernel_apart_only_for_greedy(args, greedy):
    from gvsearch.cli import _compares_greedy

    assert _compares_greedy(args) is greedy


def test_run_and_compare_start_without_an_importable_numba(monkeypatch):
    """Where numba does not import, the passes fall back to numpy: the command line's
    early load of the kernel (``load_kernel``) must not import it and fail."""
    from gvsearch.core import _backends, _numba_backend

    loaded = []
    monkeypatch.setattr(_backends, "_numba_ok", False)
    monkeypatch.setattr(_numba_backend, "_apart_moves", False)
    monkeypatch.setattr(_numba_backend, "_kernel", lambda: loaded.append(1))
    _numba_backend.load_kernel(moves=True)
    assert not loaded
