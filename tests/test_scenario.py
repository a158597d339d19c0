"""Scenario files: validation with key paths, building, round trips."""

import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gvsearch as gv
from gvsearch.scenarios._scenario import dump_toml, from_dict

EXAMPLES = sorted((Path(__file__).parent.parent / "examples").glob("*.toml"))

BASE = """
[domain]
lower = [0.0, 0.0]
upper = [10.0, 10.0]
cells = [40, 40]

[[agents]]
position = [1.0, 1.0]
sensor = { kind = "gaussian", k = 0.8, alpha = 0.6 }

[[agents]]
position = [2.0, 1.0]
sensor = { kind = "gaussian", k = 0.8, alpha = 0.08 }

[strategy]
name = "hcds"
target = 0.3
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_examples_cover_the_paper():
    names = {p.stem for p in EXAMPLES}
    for case in (1, 2, 3):
        assert {f"paper_case{case}_hsds", f"paper_case{case}_hcds"} <= names
    assert {"range_limited", "saturated", "constant_speed", "search_3d"} <= names


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_every_example_loads_and_round_trips(path):
    sc = gv.load_scenario(path)
    again = from_dict(tomllib.loads(sc.to_toml()))
    assert again.resolved().model_dump() == sc.resolved().model_dump()
    assert sc.grid().ndim in (2, 3)
    assert len(sc.sensors()) == sc.positions().shape[0]


def test_defaults_and_building(tmp_path):
    sc = gv.load_scenario(write(tmp_path, BASE))
    assert sc.density.kind == "uniform" and sc.control.law == "proportional"
    assert sc.strategy.tolerance == 0.01 and sc.strategy.max_time == 500
    assert sc.sensors()[1] == gv.GaussianSensor(0.8, 0.08)
    res = gv.run(sc)
    assert res.strategy == "hcds" and res.mean_uncertainty[-1] <= 0.3


def test_generated_agents_are_reproducible(tmp_path):
    text = (
        BASE.split("[[agents]]")[0]
        + """
[agents]
count = 5
seed = 3
k = [0.5, 0.9]
alpha = [0.05, 0.5]
radius = 4.0

[strategy]
name = "hsds"
"""
    )
    a = gv.load_scenario(write(tmp_path, text))
    b = gv.load_scenario(write(tmp_path, text, "t.toml"))
    np.testing.assert_array_equal(a.positions(), b.positions())
    ks = [s.k for s in a.sensors()]
    assert len(set(ks)) == 5 and all(0.5 <= k <= 0.9 for k in ks)
    assert all(s.radius == 4.0 for s in a.sensors())
    assert len(a.resolved().agents) == 5  # written out explicitly


@settings(max_examples=80, deadline=None)
@given(
    n=st.integers(1, 300),
    d=st.integers(1, 3),
    seed=st.integers(0, 2**32 - 1),
    scale=st.sampled_from([-300.0, -3.0, 0.0, 3.0, 150.0, 300.0]),
)
def test_the_quadratic_form_is_einsums(n, d, seed, scale):
    """The mixture bumps' ``(q - m)' S^-1 (q - m)``: the same numbers, bit for bit, as
    the einsum it replaced, for any spread (up to overflow) and any symmetric positive
    inverse, and no more warnings than einsum gives."""
    import warnings

    from gvsearch.scenarios._scenario import quadratic_form

    rng = np.random.default_rng(seed)
    diff = rng.normal(size=(n, d)) * 10.0 ** rng.uniform(scale - 1, scale + 1, size=(n, d))
    a = rng.normal(size=(d, d))
    inv = a @ a.T + np.eye(d) * rng.uniform(0.01, 2.0)
    expected = np.einsum("ni,ij,nj->n", diff, inv, diff)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.array_equal(quadratic_form(diff, inv), expected, equal_nan=True)


def test_mixture_and_file_densities(tmp_path):
    mix = (
        BASE
        + """
[density]
kind = "gaussian_mixture"
floor = 0.1
components = [{ mean = [5.0, 5.0], sigma = 1.0, weight = 2.0 },
              { mean = [2.0, 8.0], covariance = [[1.0, 0.2], [0.2, 0.5]] }]
"""
    )
    with pytest.raises(gv.ScenarioError, match=r"density.components\[0\].weight"):
        gv.load_scenario(write(tmp_path, mix))
    sc = gv.load_scenario(write(tmp_path, mix.replace("weight = 2.0", "weight = 0.9")))
    phi = sc.initial_density()
    assert phi.shape == (40, 40) and phi.min() >= 0.1 and phi.max() <= 1.0
    np.save(tmp_path / "phi.npy", phi)
    sc2 = gv.load_scenario(write(tmp_path, BASE + '[density]\nkind = "file"\npath = "phi.npy"\n'))
    np.testing.assert_array_equal(sc2.initial_density(), phi)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            ("k = 0.8, alpha = 0.6", "k = 1.2, alpha = 0.6"),
            r"agents\[0\].sensor.k: Input should be less than 1 \(got 1.2\)",
        ),
        (
            ("alpha = 0.08", "alpha = -1"),
            r"agents\[1\].sensor.alpha: Input should be greater than 0 \(got -1\)",
        ),
        (('name = "hcds"', 'name = "spiral"'), r"strategy.name: .*'hsds', 'hcds'.*spiral"),
        (("target = 0.3", "target = 0.3\ntargte = 2"), "strategy.targte: unknown key"),
        (("cells = [40, 40]", 'cells = ["a", 40]'), r"domain.cells\[0\]:.*integer.*'a'"),
        (
            ("position = [2.0, 1.0]", "position = [12.0, 1.0]"),
            r"agents\[1\].position: \[12.0, 1.0\] lies outside the domain",
        ),
        (
            ("position = [2.0, 1.0]", "position = [1.0, 1.0]"),
            r"agents\[1\].position: \[1.0, 1.0\] repeats agents\[0\]",
        ),
        (("position = [2.0, 1.0]", "position = [2.0, 1.0, 3.0]"), "has 3 coordinates"),
        (("[strategy]", "[strateg]"), "strategy: required key is missing"),
        (
            ('kind = "gaussian", k = 0.8, alpha = 0.6', 'kind = "sonar"'),
            r"agents\[0\].sensor:.*'gaussian', 'quadratic'",
        ),
        (('kind = "gaussian", k = 0.8, alpha = 0.6', 'kind = "quadratic"'), "cannot search"),
    ],
)
def test_bad_scenarios_name_the_key_and_value(tmp_path, edit, match):
    old, new = edit
    assert old in BASE
    with pytest.raises(gv.ScenarioError, match=match):
        gv.load_scenario(write(tmp_path, BASE.replace(old, new, 1)))


def test_bad_density_files(tmp_path):
    text = BASE + '[density]\nkind = "file"\npath = "phi.npy"\n'
    with pytest.raises(gv.ScenarioError, match=r"density\.path: file not found"):
        gv.load_scenario(write(tmp_path, text))
    np.save(tmp_path / "phi.npy", np.ones((10, 10)))
    with pytest.raises(gv.ScenarioError, match=r"shape \(10, 10\); domain.cells is \(40, 40\)"):
        gv.load_scenario(write(tmp_path, text))
    np.save(tmp_path / "phi.npy", np.full((40, 40), 1.5))
    with pytest.raises(gv.ScenarioError, match=r"values in \[1.5, 1.5\]"):
        gv.load_scenario(write(tmp_path, text))


def test_saturated_law_needs_speeds(tmp_path):
    text = BASE + '[control]\nlaw = "saturated"\n'
    with pytest.raises(
        gv.ScenarioError, match=r"control.max_speed: .*missing for agents \[0, 1\]"
    ):
        gv.load_scenario(write(tmp_path, text))
    sc = gv.load_scenario(write(tmp_path, text + "max_speed = 0.3\n"))
    assert sc.control_law() == gv.Saturated(0.5, 0.3)


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(gv.ScenarioError, match="not valid TOML"):
        gv.load_scenario(write(tmp_path, "[domain\n"))
    with pytest.raises(gv.ScenarioError, match="scenario file not found"):
        gv.load_scenario(tmp_path / "nope.toml")


_scalars = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=12),
)
_keys = st.text(min_size=1, max_size=8)
_values = st.recursive(
    _scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(_keys, inner, max_size=3)
    ),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(_keys, _values, max_size=6))
def test_dump_toml_round_trips(doc):
    assert tomllib.loads(dump_toml(doc)) == doc


def _crafted_header(path, shape):
    np.save(path, np.ones((40, 40)))
    raw = path.read_bytes()
    old = b"(40, 40)"
    new = repr(shape).encode()
    header_len = int.from_bytes(raw[8:10], "little")
    header = raw[10 : 10 + header_len].replace(old, new)
    header = header.rstrip(b" \n").ljust(header_len - 1) + b"\n"
    assert len(header) == header_len
    path.write_bytes(raw[:10] + header + raw[10 + header_len :])


@pytest.mark.parametrize(
    "kind, match",
    [
        ("npz", r"a \.npz archive.*numpy\.save"),
        ("complex", "holds complex128 values"),
        ("string", "holds <U1 values"),
        ("datetime", r"holds datetime64\[s\] values"),
        ("record", "holds .*'a'.* values"),
        ("huge", r"shape \(10000000000, 10000000000\)"),
        ("truncated", "cannot read"),
    ],
)
def test_density_files_of_the_wrong_kind_are_refused(tmp_path, kind, match):
    path = tmp_path / "phi.npy"
    grid = (40, 40)
    if kind == "npz":
        with path.open("wb") as fh:
            np.savez(fh, phi=np.ones(grid))
    elif kind == "huge":
        _crafted_header(path, (10**10, 10**10))
    elif kind == "truncated":
        np.save(path, np.ones(grid))
        path.write_bytes(path.read_bytes()[:500])
    else:
        dtype = {"complex": complex, "string": "U1", "datetime": "datetime64[s]"}.get(
            kind, [("a", float)]
        )
        np.save(path, np.zeros(grid, dtype=dtype))
    text = BASE + '[density]\nkind = "file"\npath = "phi.npy"\n'
    with pytest.raises(gv.ScenarioError, match=r"density\.path: .*" + match):
        gv.load_scenario(write(tmp_path, text))


def test_toml_nested_thousands_deep_is_a_clear_error(tmp_path):
    p = write(tmp_path, "a = " + "[" * 5000 + "]" * 5000)
    with pytest.raises(gv.ScenarioError, match="too deeply"):
        gv.load_scenario(p)
