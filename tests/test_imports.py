"""What importing the package costs: ``import gvsearch`` loads none of the heavy
dependencies, and every public name still resolves on first use."""

import subprocess
import sys

import pytest

import gvsearch

#: Each is a tenth of a second or more to import; ``import gvsearch`` needs none of them.
HEAVY = ("numba", "matplotlib", "scipy", "pydantic", "pandas", "xarray", "dask")


def loaded_after(code: str) -> set[str]:
    """The top-level packages in sys.modules after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport sys\nprint(*sorted({{m.split('.')[0] for m in sys.modules}}))"
    proc = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    )
    return set(proc.stdout.split())


def test_import_loads_no_heavy_dependency():
    loaded = loaded_after("import gvsearch")
    assert "gvsearch" in loaded
    assert not loaded & set(HEAVY)


def test_star_import_brings_every_public_name():
    code = (
        "from gvsearch import *\nimport gvsearch\n"
        "names = dir()\nassert all(n in names for n in gvsearch.__all__)"
    )
    assert "numba" in loaded_after(code)  # the names are real objects, not placeholders


@pytest.mark.parametrize("name", gvsearch.__all__)
def test_every_public_name_resolves(name):
    value = getattr(gvsearch, name)
    assert name in dir(gvsearch)
    if name != "__version__":
        # The very object its submodule defines, not a copy or a wrapper.
        assert getattr(sys.modules[value.__module__], name) is value


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        gvsearch.not_a_name  # noqa: B018
