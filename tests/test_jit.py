"""gvsearch's ``njit`` (``gvsearch._jit``): cached code loads without numba's refresh of
its target context, and gives what numba's own loading gives."""

import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import numpy as np

EXAMPLE = Path(__file__).parent.parent / "examples" / "paper_case1_hcds.toml"

# Counts the refreshes of numba's target contexts (the work gvsearch's njit saves), and
# records which of ``names``' dispatchers loaded from the cache and which compiled.
PROBE = """
import json, sys
import numba.core.base
refreshes = []
_refresh = numba.core.base.BaseContext.refresh
def refresh(self):
    refreshes.append(1)
    return _refresh(self)
numba.core.base.BaseContext.refresh = refresh
{code}
def counts(d):
    return [sum(d._cache_hits.values()), sum(d._cache_misses.values())]
print(json.dumps({{"refreshes": len(refreshes), "out": out,
                  "counts": {{n: counts(d) for n, d in dispatchers.items()}}}}))
"""


def probe(code: str, env: dict[str, str] | None = None) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE.format(code=textwrap.dedent(code))],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


MODULE = """
import numpy as np
from gvsearch._jit import njit

@njit()
def scaled(x, a):
    return np.sum(x * a)
"""

USE = """
import numpy as np
import jitmod
out = float(jitmod.scaled(np.arange(5.0), 2.5))
dispatchers = {"scaled": jitmod.scaled}
"""


def module_env(tmp_path: Path, source: str) -> dict[str, str]:
    """The environment of a process that imports ``source`` as ``jitmod``, with a numba
    cache of its own."""
    (tmp_path / "jitmod.py").write_text(source)
    path = os.pathsep.join([str(tmp_path), *sys.path])
    return {"PYTHONPATH": path, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}


def after_a_load(tmp_path: Path, code: str) -> object:
    """What ``code`` computes in a process that first loaded ``jitmod.scaled`` from the
    cache, without a refresh."""
    env = module_env(tmp_path, MODULE)
    probe(USE, env)
    got = probe(USE + textwrap.dedent(code), env)
    assert got["counts"]["scaled"] == [1, 0]
    return got["out"]


def test_a_cached_function_loads_without_a_refresh_and_gives_the_same(tmp_path):
    env = module_env(tmp_path, MODULE)
    cold = probe(USE, env)
    warm = probe(USE, env)
    # Compiled first, with numba's refresh (its compiler's); then loaded, without one.
    assert cold["counts"]["scaled"] == [0, 1] and cold["refreshes"] > 0
    assert warm["counts"]["scaled"] == [1, 0] and warm["refreshes"] == 0
    assert warm["out"] == cold["out"] == 25.0


def test_after_a_load_without_refresh_numba_compiles_what_needs_its_registries(tmp_path):
    # The refresh skipped installs numba's implementations (np.linalg's among them): a
    # function compiled afterwards in the same process must still find them.
    code = """
        import numba
        norm = numba.njit(lambda v: np.linalg.norm(v))
        out = [out, float(norm(np.array([3.0, 4.0])))]
    """
    assert after_a_load(tmp_path, code) == [25.0, 5.0]


PARALLEL_MODULE = """
import numba
import numpy as np
from gvsearch._jit import njit

@njit(parallel=True)
def total(x):
    s = 0.0
    for i in numba.prange(x.size):
        s += x[i] * x[i]
    return s

@numba.njit(cache=True)
def plain(x):
    return np.sum(x)
"""

PARALLEL_USE = """
import numpy as np
import jitmod
x = np.arange(1000.0)
out = [float(jitmod.total(x)), len(refreshes), numba.get_num_threads()]
out.append(float(jitmod.plain(x)))
dispatchers = {"total": jitmod.total, "plain": jitmod.plain}
"""


def test_a_parallel_function_loads_without_a_refresh_and_numbas_own_load_as_before(tmp_path):
    # A parallel loop's code needs numba's threads, which its cached code starts itself
    # (numba's reload hook for parfors), not the refresh; and only gvsearch's functions
    # load without the refresh: another cached function of the process loads as numba
    # loads it.
    env = module_env(tmp_path, PARALLEL_MODULE)
    cold = probe(PARALLEL_USE, env)
    warm = probe(PARALLEL_USE, env)
    assert cold["counts"] == {"total": [0, 1], "plain": [0, 1]}
    assert warm["counts"] == {"total": [1, 0], "plain": [1, 0]}
    total, refreshes_then, threads, plain = warm["out"]
    assert refreshes_then == 0 and warm["refreshes"] > 0  # plain's load refreshed
    assert total == cold["out"][0] == float(sum(i * i for i in range(1000)))
    assert plain == cold["out"][3] and threads >= 1


def test_njit_falls_back_to_numbas_loading(monkeypatch):
    # Where numba's cache lacks the private method relied on, or its JIT is disabled,
    # gvsearch's njit is numba's.
    import numba
    import numba.core.caching

    from gvsearch._jit import njit

    def f(x):
        return x + 1

    assert "load_overload" in vars(njit()(f)._cache)
    # A dependency without a file of its own (zipped, frozen) counts as unchanged.
    zipped = types.ModuleType("zipped")
    zipped.__file__ = "/nowhere/app.zip/zipped.py"
    stamp = njit(depends=(zipped,))(f)._cache._cache_file._source_stamp
    assert stamp[1:] == (("zipped", None),)
    assert "load_overload" not in vars(numba.njit(cache=True)(f)._cache)
    monkeypatch.delattr(numba.core.caching.Cache, "_load_overload")
    assert "load_overload" not in vars(njit()(f)._cache)
    monkeypatch.setattr(numba.core.config, "DISABLE_JIT", True)
    assert njit(parallel=True)(f) is f


def test_after_a_load_without_refresh_numba_types_function_objects(tmp_path):
    # numba types a WrapperAddressProtocol argument through a module that only the
    # refresh imported; gvsearch's njit imports it, as the refresh of its loads did.
    code = """
        import ctypes, numba
        from numba import types
        cos = ctypes.cast(ctypes.CDLL(None).cos, ctypes.c_void_p).value
        class Cos(types.WrapperAddressProtocol):
            def __wrapper_address__(self):
                return cos
            def signature(self):
                return types.float64(types.float64)
        call = numba.njit(lambda f, x: f(x))
        out = [out, call(Cos(), 0.0)]
    """
    assert after_a_load(tmp_path, code) == [25.0, 1.0]


DEPENDENT = """
import numpy as np
import jitconst
from jitconst import K
from gvsearch._jit import njit

@njit(depends=(jitconst,))
def scaled(x, a):
    return np.sum(x * a) * K
"""


def test_a_function_compiles_again_when_a_module_it_depends_on_changes(tmp_path):
    # K's value is in the compiled code: numba's cache, which stamps the function's own
    # file only, would keep the code made with the old value.
    const = tmp_path / "jitconst.py"
    const.write_text("K = 2.0\n")
    env = module_env(tmp_path, DEPENDENT)
    assert probe(USE, env)["out"] == 50.0
    assert probe(USE, env)["counts"]["scaled"] == [1, 0]
    # Touched, not changed: the cached code serves.
    st = const.stat()
    os.utime(const, ns=(st.st_atime_ns, st.st_mtime_ns + 10**10))
    assert probe(USE, env)["counts"]["scaled"] == [1, 0]
    # Changed with its size and time kept (cp -p, tar): compiled again.
    const.write_text("K = 3.0\n")
    os.utime(const, ns=(st.st_atime_ns, st.st_mtime_ns))
    changed = probe(USE, env)
    assert changed["counts"]["scaled"] == [0, 1] and changed["out"] == 75.0
    assert probe(USE, env)["counts"]["scaled"] == [1, 0]


def test_the_kernels_functions_depend_on_the_modules_whose_constants_they_hold():
    import numba

    from gvsearch.core import _moves_kernel, _numba_kernel, _sensors, _team

    for module, wanted in [
        (_numba_kernel, {_sensors.__name__, _team.__name__}),
        (_moves_kernel, {_numba_kernel.__name__, _sensors.__name__, _team.__name__}),
    ]:
        found = [
            v for v in vars(module).values() if isinstance(v, numba.core.dispatcher.Dispatcher)
        ]
        assert found
        for dispatcher in found:
            stamp = dispatcher._cache._cache_file._source_stamp
            assert {part[0] for part in stamp[1:]} == wanted, dispatcher


KERNEL_PASS = f"""
import gvsearch as gv
from gvsearch.core import _numba_kernel as K
sc = gv.load_scenario({str(EXAMPLE)!r})
out = []
for backend in ("numba", "numpy"):
    sim = sc.simulation(backend=backend)
    for _ in range(3):
        sim.step()
    out.append(sim.result().labels.ravel().tolist())
dispatchers = {{"_sweep": K._sweep, "_tile": K._tile, "_finish": K._finish}}
"""


def test_a_warm_run_loads_the_kernel_without_a_refresh():
    # The first process compiles what the cache lacks (the suite's earlier tests have
    # usually done it); the second loads everything.
    first = probe(KERNEL_PASS)
    warm = probe(KERNEL_PASS)
    assert all(counts == [1, 0] for counts in warm["counts"].values()), warm["counts"]
    assert warm["refreshes"] == 0
    # The loaded kernel's labels are the numpy reference's, and the compiled one's.
    assert warm["out"][0] == warm["out"][1] == first["out"][0]


def test_with_numbas_jit_disabled_a_run_falls_back_to_the_reference(tmp_path):
    # NUMBA_DISABLE_JIT (numba's debugging switch) leaves the kernel's leaves plain
    # Python functions, which it cannot call: the passes warn and run on numpy.
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "gvsearch", "run", str(EXAMPLE), "--out", str(out), "-q"]
    cmd += ["--no-figures"]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, env={**os.environ, "NUMBA_DISABLE_JIT": "1"}
    )
    assert proc.returncode == 0, proc.stderr
    assert "numba's JIT is disabled (NUMBA_DISABLE_JIT)" in proc.stderr
    assert "tens of times slower; using the numpy reference" in proc.stderr
    import gvsearch as gv

    ref = gv.run(EXAMPLE, backend="numpy")
    got = gv.SearchResult.load(out / "result.nc")
    np.testing.assert_array_equal(got.labels, ref.labels)
