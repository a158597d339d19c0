"""What importing the package costs: ``import gvsearch`` loads none of the heavy
dependencies, every public name still resolves on first use, and the command line loads
what a command needs only when it runs."""

import subprocess
import sys
from pathlib import Path

import pytest

import gvsearch

EXAMPLE = Path(__file__).parent.parent / "examples" / "paper_case1_hcds.toml"

#: Each is a tenth of a second or more to import; ``import gvsearch`` needs none of them.
HEAVY = ("numba", "matplotlib", "scipy", "pydantic", "pandas", "xarray", "dask")


def modules_after(code: str) -> set[str]:
    """sys.modules after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport sys\nprint(*sys.modules)"
    proc = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    )
    return set(proc.stdout.split())


def loaded_after(code: str) -> set[str]:
    """The top-level packages in sys.modules after running ``code`` in a fresh interpreter."""
    return {m.split(".")[0] for m in modules_after(code)}


def test_import_loads_no_heavy_dependency():
    loaded = loaded_after("import gvsearch")
    assert "gvsearch" in loaded
    assert not loaded & set(HEAVY)


def test_star_import_brings_every_public_name():
    code = (
        "from gvsearch import *\nimport gvsearch\n"
        "names = dir()\nassert all(n in names for n in gvsearch.__all__)"
    )
    # The names are real objects, not placeholders: their submodules were imported.
    assert {"gvsearch.core._partition", "gvsearch.results._result"} <= modules_after(code)


@pytest.mark.parametrize("name", gvsearch.__all__)
def test_every_public_name_resolves(name):
    value = getattr(gvsearch, name)
    assert name in dir(gvsearch)
    if name != "__version__":
        # The very object its submodule defines, not a copy or a wrapper.
        assert getattr(sys.modules[value.__module__], name) is value


def test_subpackages_are_attributes_without_importing_them_first():
    # As with an eager package: gvsearch.core.config, gvsearch.runs.RunInterrupted.
    code = (
        "import gvsearch as gv\n"
        "gv.core.config.NUM_THREADS = 1\n"
        "assert gv.runs.RunInterrupted.__name__ == 'RunInterrupted'"
    )
    assert "gvsearch.runs" in modules_after(code)


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        gvsearch.not_a_name  # noqa: B018


def test_command_line_help_loads_no_heavy_dependency():
    code = (
        "from gvsearch.cli import app\n"
        "try:\n    app(['--help'], prog_name='gvsearch')\nexcept SystemExit:\n    pass"
    )
    assert not loaded_after(code) & set(HEAVY)


@pytest.mark.parametrize(
    ("flag", "helper", "matplotlib"),
    [("--figures", "1", False), ("--figures", "0", True), ("--no-figures", "1", False)],
    ids=["figures-in-helper", "figures-here", "no-figures"],
)
def test_a_run_loads_nothing_it_does_not_use(tmp_path, flag, helper, matplotlib):
    code = (
        "import os\n"
        f"os.environ['GVSEARCH_FIGURE_PROCESS'] = {helper!r}\n"
        "from gvsearch.cli import app\n"
        f"args = ['run', {str(EXAMPLE)!r}, '--out', {str(tmp_path / 'out')!r}, '-q', {flag!r}]\n"
        "try:\n    app(args, prog_name='gvsearch')\nexcept SystemExit as e:\n"
        "    assert not e.code, e.code"
    )
    loaded = modules_after(code)
    out = tmp_path / "out"
    assert "gvsearch.runs._runner" in loaded and (out / "result.nc").is_file()
    assert (out / "phi.png").is_file() == (flag == "--figures")
    # The figure helper draws them: this process imports no matplotlib at all.
    assert ("matplotlib.figure" in loaded) == matplotlib
    unused = ("gvsearch.decentralized", "gvsearch.studies._sweep", "scipy.sparse", "pandas")
    unused += ("xarray", "dask", "matplotlib.pyplot", "scipy.spatial")
    if not matplotlib:
        unused += ("matplotlib",)
    assert not {m for m in loaded if m.startswith(unused)}
