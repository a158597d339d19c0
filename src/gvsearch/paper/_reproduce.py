"""The paper's experiments (Sections IV.E and X), regenerated and its claims checked.

Every number in the claims table is measured from runs made here; nothing is typed in.
Where the paper leaves a value out, the choice is made once, in :data:`CHOICES`, and
the example scenarios ``examples/paper_case*_*.toml`` hold the same values (a test
keeps the two in step).
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core._partition import partition
from ..core._sensors import GaussianSensor
from ..results._result import SearchResult
from ..runs._runner import run as run_scenario
from ..scenarios._scenario import Scenario, from_dict
from ..space._grid import Grid

__all__ = ["CASES", "CHOICES", "Claim", "paper_scenario", "reproduce"]

PAPER_ALPHAS = (0.6, 0.08, 0.05, 0.2)
PAPER_KS = (0.9, 0.5, 0.7, 0.3)

#: The three parameter cases of Figures "betacases", "trajfig" and "densfig".
CASES: dict[int, dict[str, Any]] = {
    1: {"title": "Case 1: k = 0.8, α varying", "k": (0.8,) * 4, "alpha": PAPER_ALPHAS},
    2: {"title": "Case 2: α = 0.1, k varying", "k": PAPER_KS, "alpha": (0.1,) * 4},
    3: {"title": "Case 3: k and α varying", "k": PAPER_KS, "alpha": PAPER_ALPHAS},
}

#: Values the paper does not state, chosen here.
CHOICES: dict[str, Any] = {
    "domain": "[0, 10] x [0, 10] (stated in Section X)",
    "agents": 4,
    "start": [[1.0, 1.0], [1.5, 1.0], [1.0, 1.5], [1.5, 1.5]],
    "partition_nodes": [[3.0, 8.0], [3.5, 5.5], [1.5, 2.5], [6.5, 3.0]],
    "density": "uniform, phi0 = 1",
    "control": "proportional, gain 0.5, dt = 1",
    "tolerance": 0.1,
    "target": 0.05,
    "max_time": 500,
    "case2_k": list(PAPER_KS),
    "level": 0.8,
}


def paper_scenario(case: int, strategy: str, *, cells: int = 200) -> Scenario:
    """The scenario of the paper's Section X for ``case`` (1, 2, 3) and ``strategy``."""
    spec = CASES[case]
    agents = [
        {"position": p, "sensor": {"kind": "gaussian", "k": k, "alpha": a}}
        for p, k, a in zip(CHOICES["start"], spec["k"], spec["alpha"])
    ]
    return from_dict(
        {
            "name": f"paper_case{case}_{strategy}",
            "description": f"{spec['title']}; {strategy.upper()}",
            "domain": {"lower": [0.0, 0.0], "upper": [10.0, 10.0], "cells": [cells, cells]},
            "density": {"kind": "uniform", "value": 1.0},
            "agents": agents,
            "strategy": {
                "name": strategy,
                "tolerance": CHOICES["tolerance"],
                "target": CHOICES["target"],
                "max_time": CHOICES["max_time"],
                "dt": 1.0,
            },
            "control": {"law": "proportional", "gain": 0.5},
        }
    )


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and what this run measured.

    ``kind`` is ``"claim"`` (a statement of the paper, checked), ``"number"`` (a number
    the paper reports, compared with this run's; ``holds`` says whether they agree within
    a factor 1.5, and ``measured`` why they differ when they do) or ``"illustration"``
    (a situation the paper describes, built here on purpose).
    """

    id: str
    section: str
    claim: str
    measured: str
    holds: bool
    kind: str = "claim"


def _first_time_below(res: SearchResult, level: float) -> tuple[float | None, int | None]:
    hit = np.flatnonzero(res.mean_uncertainty <= level)
    if not hit.size:
        return None, None
    return float(res.time[hit[0]]), int(res.search_count[hit[0]])


def turning_angle(res: SearchResult) -> float:
    """Total turning of all agents' paths, in radians (0 for straight lines).

    Steps shorter than 1e-9 are skipped: an agent at rest has no heading.
    """
    total = 0.0
    for i in range(res.n_agents):
        steps = np.diff(res.positions[:, i, :], axis=0)
        steps = steps[np.linalg.norm(steps, axis=1) > 1e-9]
        if len(steps) < 2:
            continue
        u = steps / np.linalg.norm(steps, axis=1)[:, None]
        cos = np.clip((u[1:] * u[:-1]).sum(axis=1), -1.0, 1.0)
        total += float(np.arccos(cos).sum())
    return total


def speed_variation(res: SearchResult) -> float:
    """Total variation of the team's speed over time: how unsmooth distance(t) is."""
    speed = np.linalg.norm(np.diff(res.positions, axis=0), axis=2).sum(axis=1)
    return float(np.abs(np.diff(speed)).sum())


def _fmt(x: float | None) -> str:
    return "never" if x is None else f"{x:g}"


def _case2_line_distance(grid: Grid, pos: np.ndarray, ks, alpha: float) -> float:
    """Largest distance, in cell widths, of a Case 2 boundary face from eq. (line)."""
    labels = partition(grid, pos, [GaussianSensor(k, alpha) for k in ks]).labels
    pts = grid.points().reshape((*grid.shape, 2))
    worst = 0.0
    for axis in (0, 1):
        lab = np.moveaxis(labels, axis, 0)
        q = np.moveaxis(pts, axis, 0)
        faces = np.argwhere(lab[:-1] != lab[1:])
        i, j = lab[:-1][tuple(faces.T)], lab[1:][tuple(faces.T)]
        mid = 0.5 * (q[:-1][tuple(faces.T)] + q[1:][tuple(faces.T)])
        p1, p2 = pos[i], pos[j]
        k1, k2 = np.asarray(ks)[i], np.asarray(ks)[j]
        # y = M x + C with the paper's M and C, as M x - y + C = 0.
        m = (p1[:, 0] - p2[:, 0]) / (p2[:, 1] - p1[:, 1])
        c = (np.log(k1 / k2) / alpha + (p2**2).sum(1) - (p1**2).sum(1)) / (
            2 * (p2[:, 1] - p1[:, 1])
        )
        d = np.abs(m * mid[:, 0] - mid[:, 1] + c) / np.hypot(m, 1.0)
        worst = max(worst, float(d.max(initial=0.0)))
    return worst / float(grid.spacing[0])


def measure_claims(
    runs: dict[tuple[int, str], SearchResult], *, cells: int, level: float
) -> list[Claim]:
    """Check the claims of Sections IV.E and X on ``runs`` (keys: (case, strategy))."""
    claims: list[Claim] = []
    grid = Grid.square(10.0, cells)
    target = CHOICES["target"]
    for case in CASES:
        hs, hc = runs[case, "hsds"], runs[case, "hcds"]
        ts, ns = _first_time_below(hs, target)
        tc, nc = _first_time_below(hc, target)
        ls, _nls = _first_time_below(hs, level)
        lc, _nlc = _first_time_below(hc, level)
        claims.append(
            Claim(
                f"X.{case}.time",
                "X",
                f"Case {case}: HCDS reaches mean uncertainty {target:g} in fewer time steps "
                "than HSDS",
                f"HCDS {_fmt(tc)} vs HSDS {_fmt(ts)} time steps (to {level:g}: HCDS {_fmt(lc)},"
                f" HSDS {_fmt(ls)})",
                tc is not None and (ts is None or tc < ts),
            )
        )
        claims.append(
            Claim(
                f"X.{case}.searches",
                "X",
                f"Case {case}: HSDS needs fewer searches than HCDS to reach {target:g}",
                f"HSDS {_fmt(ns)} vs HCDS {_fmt(nc)} searches",
                ns is not None and nc is not None and ns < nc,
            )
        )
        claims.append(
            Claim(
                f"X.{case}.paths",
                "X",
                f"Case {case}: HCDS trajectories are shorter than HSDS trajectories",
                f"total path length HCDS {hc.path_length.sum():.2f} vs HSDS "
                f"{hs.path_length.sum():.2f}",
                bool(hc.path_length.sum() < hs.path_length.sum()),
            )
        )
        both = [r.mean_uncertainty[-1] for r in (hs, hc)]
        claims.append(
            Claim(
                f"VI-VII.{case}.converge",
                "VI, VII (Theorems 5, 6)",
                f"Case {case}: both strategies drive the mean uncertainty below {target:g}",
                f"final mean uncertainty HSDS {both[0]:.4f}, HCDS {both[1]:.4f}",
                bool(max(both) <= target),
            )
        )
        h = hs.objective
        first = int(np.flatnonzero(hs.searched)[0]) if hs.n_searches else h.size - 1
        drops = np.diff(h[: first + 1])
        claims.append(
            Claim(
                f"IV.{case}.monotone",
                "IV.D (Theorem 2)",
                f"Case {case}: the objective never decreases during the first HSDS deployment",
                f"H from {h[0]:.3f} to {h[first]:.3f} over {first} steps; "
                f"largest decrease {max(0.0, -drops.min(initial=0.0)):.2e}",
                bool(np.all(drops >= -1e-12 * abs(h).max())),
            )
        )

    nodes = np.array(CHOICES["partition_nodes"])
    part1 = partition(grid, nodes, [GaussianSensor(0.8, a) for a in PAPER_ALPHAS])
    claims.append(
        Claim(
            "IV.E.nested",
            "IV.E (Case 1 figure)",
            "Case 1: the α = 0.6 cell is embedded in the α = 0.08 cell",
            f"cell of α = 0.6 enclosed by agent {part1.enclosed_by[0]} (α = 0.08 is agent 1)",
            bool(part1.enclosed_by[0] == 1),
        )
    )
    claims.append(
        Claim(
            "IV.E.split",
            "IV.E (Case 1 figure)",
            "Case 1: the α = 0.05 cell is split in two",
            f"the α = 0.05 cell has {part1.n_pieces[2]} face-connected pieces",
            bool(part1.n_pieces[2] == 2),
        )
    )
    part_k = partition(grid, nodes, [GaussianSensor(0.3, a) for a in PAPER_ALPHAS])
    same = bool(np.array_equal(part1.labels, part_k.labels))
    claims.append(
        Claim(
            "IV.E.k",
            "IV.E (Case 1)",
            "Case 1: the common k does not change the partition",
            f"labels with k = 0.8 and k = 0.3 {'identical' if same else 'differ'}",
            same,
        )
    )
    pts = grid.points()
    dist = np.linalg.norm(pts[:, None] - nodes[None], axis=2) * np.sqrt(PAPER_ALPHAS)
    agree = float(np.mean(np.argmin(dist, 1) == part1.labels.ravel()))
    claims.append(
        Claim(
            "IV.E.mwv",
            "IV.E (Case 1)",
            "Case 1 is the multiplicatively weighted Voronoi partition with weights sqrt(α)",
            f"{100 * agree:.3f}% of cells agree",
            agree == 1.0,
        )
    )
    worst = _case2_line_distance(grid, nodes, PAPER_KS, 0.1)
    claims.append(
        Claim(
            "IV.E.straight",
            "IV.E (Theorem, Case 2)",
            "Case 2: cell boundaries are the straight lines of eq. (line)",
            f"every boundary face lies within {worst:.2f} cell widths of its line",
            worst <= 1.0,
        )
    )
    for case in CASES:
        hs, hc = runs[case, "hsds"], runs[case, "hcds"]
        ts, tc = turning_angle(hs), turning_angle(hc)
        claims.append(
            Claim(
                f"X.{case}.smooth",
                "X",
                f"Case {case}: HCDS trajectories are smoother than HSDS trajectories",
                f"total turning angle HCDS {tc:.2f} rad vs HSDS {ts:.2f} rad",
                tc < ts,
            )
        )
        vs, vc = speed_variation(hs), speed_variation(hc)
        claims.append(
            Claim(
                f"IX.{case}.distance",
                "IX (Figure dns_step_illustrate)",
                f"Case {case}: distance travelled against time is smoother for HCDS",
                f"total variation of the team's speed HCDS {vc:.3f} vs HSDS {vs:.3f}",
                vc < vs,
            )
        )
    claims.extend(_paper_numbers(runs, level))
    claims.append(_inactive_claim(cells))
    return claims


def _paper_numbers(runs: dict[tuple[int, str], SearchResult], level: float) -> list[Claim]:
    """The numbers Section X reports for Case 1, against this run's."""
    out = []
    reason = (
        "the paper gives neither the gain, the tolerance, the start nor the grid; on a "
        "10 x 10 square its sensors are strong, so one HCDS step already searches most of "
        "Q, and HSDS's time is set by its tolerance (docs/equations.md)"
    )
    for strat, paper in (("hsds", 20.0), ("hcds", 6.0)):
        t, _ = _first_time_below(runs[1, strat], level)
        agree = t is not None and paper / 1.5 <= t <= paper * 1.5
        out.append(
            Claim(
                f"X.1.{strat}_steps",
                "X (Figure densfig a)",
                f"Case 1: {strat.upper()} needs about {paper:g} time steps to bring the mean "
                f"uncertainty below {level:g}",
                f"{_fmt(t)} time steps" + ("" if agree else f"; differs: {reason}"),
                agree,
                kind="number",
            )
        )
    return out


def _inactive_claim(cells: int) -> Claim:
    """Under extreme heterogeneity the weakest agent can end with an empty cell."""
    sc = from_dict(
        {
            "name": "extreme_heterogeneity",
            "domain": {"lower": [0.0, 0.0], "upper": [10.0, 10.0], "cells": [cells, cells]},
            "agents": [
                {"position": [5.0, 5.0], "sensor": {"kind": "gaussian", "k": 0.95, "alpha": 0.02}},
                {"position": [4.5, 5.5], "sensor": {"kind": "gaussian", "k": 0.9, "alpha": 0.3}},
                {"position": [5.5, 4.5], "sensor": {"kind": "gaussian", "k": 0.05, "alpha": 1.0}},
            ],
            "strategy": {"name": "hsds", "tolerance": 0.1, "target": 0.05, "max_time": 300},
        }
    )
    res = run_scenario(sc, save_phi="none")
    return Claim(
        "IV.B.inactive",
        "IV.B",
        "An agent whose sensor is dominated everywhere owns no cell and does not search "
        "(an invented team, k = 0.95, 0.9, 0.05)",
        f"final cell sizes {res.cell_sizes.tolist()}; {res.n_inactive} inactive",
        bool(res.cell_sizes[2] == 0),
        kind="illustration",
    )


_VERDICT = {"claim": ("yes", "NO"), "number": ("agrees", "differs"), "illustration": ("yes", "NO")}


def claims_markdown(claims: list[Claim]) -> str:
    lines = ["| id | section | kind | claim | measured | holds |", "|---|---|---|---|---|---|"]
    for c in claims:
        verdict = _VERDICT[c.kind][0 if c.holds else 1]
        lines.append(f"| {c.id} | {c.section} | {c.kind} | {c.claim} | {c.measured} | {verdict} |")
    return "\n".join(lines) + "\n"


def claims_csv(claims: list[Claim]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["id", "section", "kind", "claim", "measured", "holds"])
    for c in claims:
        w.writerow([c.id, c.section, c.kind, c.claim, c.measured, str(c.holds).lower()])
    return buf.getvalue()


def _figures(runs, folder: Path, cells: int, dpi: int) -> list[str]:
    import matplotlib.pyplot as plt

    from ..figures import _plot as plot

    grid = Grid.square(10.0, cells)
    nodes = np.array(CHOICES["partition_nodes"])
    names = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(folder / name, dpi=dpi)
        plt.close(fig)
        names.append(name)

    fig, axes = plt.subplots(2, 3, figsize=(15, 9.5))
    for col, case in enumerate(CASES):
        spec = CASES[case]
        team = [GaussianSensor(k, a) for k, a in zip(spec["k"], spec["alpha"])]
        plot.plot_sensors(team, r_max=8.0, ax=axes[0, col])
        axes[0, col].set_title(f"({'abc'[col]}) {spec['title']}")
        plot.plot_partition(grid, nodes, team, ax=axes[1, col])
        axes[1, col].set_title(f"({'def'[col]}) {spec['title']}")
    save(fig, "betacases.png")

    fig, axes = plt.subplots(2, 3, figsize=(15, 10))
    for row, strat in enumerate(("hsds", "hcds")):
        for col, case in enumerate(CASES):
            plot.plot_trajectories(runs[case, strat], legend="inside", ax=axes[row, col])
            axes[row, col].set_title(
                f"({'abcdef'[3 * row + col]}) {strat.upper()}, {CASES[case]['title']}"
            )
    save(fig, "trajfig.png")

    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    for col, case in enumerate(CASES):
        pair = [runs[case, "hsds"], runs[case, "hcds"]]
        plot.plot_uncertainty(pair, against="time", ax=axes[0, col])
        # HCDS finishes in a tenth of HSDS's time: a symmetric log axis shows both.
        axes[0, col].set_xscale("symlog", linthresh=10)
        axes[0, col].set_xlim(left=0)
        axes[0, col].set_xlabel("time (linear to 10, then logarithmic)")
        axes[0, col].set_title(f"({'abc'[col]}) {CASES[case]['title']}")
        plot.plot_uncertainty(pair, against="searches", ax=axes[1, col])
        axes[1, col].set_title(f"({'def'[col]}) {CASES[case]['title']}")
    save(fig, "densfig.png")

    # Figure sensor_range_fig: f_tilde (held at f(R) beyond R) solid, f_hat dotted, R = 6.
    fig, ax = plt.subplots(figsize=(5.5, 4))
    r = np.linspace(0.0, 9.0, 500)
    radius = 6.0
    sensor = GaussianSensor(0.8, 0.05, radius=radius)
    f_tilde = 0.8 * np.exp(-0.05 * np.minimum(r, radius) ** 2)
    f_hat = GaussianSensor(0.8, 0.05, radius=radius, shifted=True).effectiveness(r)
    ax.plot(r, f_tilde, "-", color="#0072B2", lw=2, label="f̃ (held at f(R) beyond R)")
    ax.plot(r, f_hat, ":", color="#D55E00", lw=2.5, label="f̂ = f̃ − f(R) (zero beyond R)")
    ax.axvline(radius, color="0.5", lw=0.8, ls="--")
    ax.annotate("R = 6", (radius, 0.75), xytext=(5, 0), textcoords="offset points")
    ax.set_xlabel("distance r")
    ax.set_ylabel("effectiveness")
    ax.set_title(f"Range-limited sensor ({sensor.describe()})")
    ax.set_xlim(0, 9)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, "sensor_range_fig.png")

    # Figure dns_step_illustrate: distance travelled against time, searches marked '*'.
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, strat, letter in zip(axes, ("hsds", "hcds"), "ab"):
        res = runs[1, strat]
        dist = np.r_[0.0, np.linalg.norm(np.diff(res.positions, axis=0), axis=2).sum(axis=1)]
        travelled = np.cumsum(dist)
        ax.plot(res.time, travelled, "-", color=plot.STRATEGY_STYLE[strat][0], lw=1.5)
        ax.plot(
            res.time[res.searched],
            travelled[res.searched],
            "*",
            color="black",
            ms=6,
            label="search",
        )
        ax.set_xlabel("time step")
        ax.set_title(f"({letter}) {strat.upper()}, Case 1")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    axes[0].set_ylabel("distance travelled by the team")
    axes[0].set_xlim(0, max(r.time[-1] for r in (runs[1, "hsds"], runs[1, "hcds"])))
    save(fig, "dns_step_illustrate.png")
    return names


def _readme(claims: list[Claim], figures: list[str], cells: int) -> str:
    own = [c for c in claims if c.kind == "claim"]
    numbers = [c for c in claims if c.kind == "number"]
    held = f"{sum(c.holds for c in own)} of {len(own)} claims hold"
    agree = f"{sum(c.holds for c in numbers)} of {len(numbers)} of the paper's numbers agree"
    choice_lines = "\n".join(f"- **{k}**: {v}" for k, v in CHOICES.items())
    figs = "\n".join(f"![{f}]({f})" for f in figures)
    return f"""# The paper's experiments, regenerated by `gvsearch reproduce`

Guruprasad & Ghose, *Generalized Voronoi Partition Based Multi-Agent Search using
Heterogeneous Sensors*, Sections IV.E and X, on a {cells} x {cells} grid.

{held}; {agree} (within a factor 1.5). Every number below was measured by this run.

## Values the paper leaves out, and the choices made

{choice_lines}

`partition_nodes` are the node positions of the partition figures (chosen so that
Case 1 shows both a nested and a split cell, as the paper's figure does); `start` are
the initial positions of the search runs. `level` is the paper's 0.8 mean-uncertainty
mark ("HSDS about 20 time steps, HCDS about 6"). The paper's sensors are so strong on a
10 x 10 square that absolute numbers differ from its figures; the comparisons it draws
are what the claims check.

## Claims

{claims_markdown(claims)}
## Figures

{figs}
"""


def reproduce(
    out: str | os.PathLike[str],
    *,
    cells: int = 200,
    dpi: int = 100,
    progress: Callable[[str], None] | None = None,
) -> list[Claim]:
    """Run the paper's experiments and write figures, ``claims.csv``, ``claims.md`` and
    ``README.md`` into ``out`` (atomically: a temporary folder renamed at the end).

    Parameters
    ----------
    out : path
    cells : int, default 200
        Grid cells per side of the 10 x 10 square.
    dpi : int, default 100
    progress : callable, optional
        Called with a short message as each experiment finishes.

    Returns
    -------
    list of Claim

    Raises
    ------
    OutputError
        If ``out`` holds anything but an earlier ``reproduce`` output (checked first).
    """
    from .._io import output_lock, prepare_output

    # Replaces only an earlier reproduce output, and says so before the long work.
    target = prepare_output(out, overwrite=True, kind="reproduce")
    with output_lock(target):
        return _reproduce(target, cells=cells, dpi=dpi, progress=progress)


def _reproduce(
    out: Path, *, cells: int, dpi: int, progress: Callable[[str], None] | None
) -> list[Claim]:
    from .._io import atomic_directory

    say = progress or (lambda msg: None)
    runs: dict[tuple[int, str], SearchResult] = {}
    for case in CASES:
        for strat in ("hsds", "hcds"):
            runs[case, strat] = run_scenario(paper_scenario(case, strat, cells=cells))
            say(f"case {case} {strat.upper()}")
    claims = measure_claims(runs, cells=cells, level=CHOICES["level"])
    say("claims")
    with atomic_directory(out, overwrite=True, kind="reproduce") as tmp:
        figures = _figures(runs, tmp, cells, dpi)
        say("figures")
        (tmp / "claims.csv").write_text(claims_csv(claims))
        (tmp / "claims.md").write_text(claims_markdown(claims))
        (tmp / "README.md").write_text(_readme(claims, figures, cells))
    return claims
