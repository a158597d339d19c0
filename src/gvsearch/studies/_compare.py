"""Every strategy on the same team: ``gvsearch compare``.

:func:`compare` runs a scenario once per strategy (HSDS, HCDS and the baselines of
:mod:`gvsearch.strategies._baselines`) with the same agents, sensors, speeds, time
step and horizon, and writes ``compare.csv``, ``compare.png``, ``compare.md`` and one
normal run folder per strategy. Every run searches up to the horizon (the stopping
target is set to 0) so that POS at the horizon and the times to reach POS levels are
measured on equal terms.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._io import atomic_directory, output_lock, prepare_output
from ..results._result import SearchResult
from ..runs._figure_process import FiguresAside
from ..runs._outputs import FIGURE_DRAWER, write_run
from ..scenarios._scenario import Scenario, from_dict, load_scenario
from ..strategies._baselines import sweep_width
from ..strategies._strategy import STRATEGIES

__all__ = ["DEFAULT_STRATEGIES", "Comparison", "StrategyRuns", "compare"]

#: What ``gvsearch compare`` runs without ``--strategies``.
DEFAULT_STRATEGIES = ("hsds", "hcds", "lawnmower", "expanding_square", "random", "greedy")
#: Metrics of compare.csv, and whether larger is better.
METRICS: dict[str, bool] = {
    "pos_final": True,
    "t50": False,
    "t90": False,
    "expected_time_to_find": False,
    "distance": False,
    "searches": False,
}
#: The measures a strategy wins on (distance and searches are costs, not goals).
JUDGED = ("pos_final", "t50", "t90", "expected_time_to_find")


@dataclass
class StrategyRuns:
    """The replicates of one strategy (one run unless the strategy is randomized)."""

    name: str
    scenario: Scenario
    results: list[SearchResult] = field(default_factory=list)

    def values(self, metric: str, horizon: float) -> NDArray[np.float64]:
        """One value per replicate; a level never reached counts as the horizon."""
        out = []
        for r in self.results:
            if metric in ("t50", "t90"):
                t = getattr(r, metric)
                out.append(horizon if t is None else t)
            elif metric == "distance":
                out.append(float(r.path_length.sum()))
            elif metric == "searches":
                out.append(float(r.n_searches))
            else:
                out.append(float(getattr(r, metric)))
        return np.asarray(out, dtype=np.float64)

    def reached(self, metric: str) -> int:
        """Replicates whose POS reached the level of ``t50`` / ``t90``."""
        return sum(getattr(r, metric) is not None for r in self.results)


@dataclass
class Comparison:
    """What :func:`compare` measured; :meth:`rows` is compare.csv."""

    runs: list[StrategyRuns]
    horizon: float
    speeds: NDArray[np.float64]
    widths: NDArray[np.float64]
    area: float
    prior: NDArray[np.float64]

    def rows(self) -> list[dict[str, Any]]:
        """One row per strategy: mean of each metric, and a 95 % interval over
        replicates (Student t) where a strategy ran more than once."""
        from scipy import stats

        multi = any(len(s.results) > 1 for s in self.runs)
        rows = []
        for s in self.runs:
            row: dict[str, Any] = {"strategy": s.name}
            spread: dict[str, Any] = {}
            for m in METRICS:
                v = s.values(m, self.horizon)
                row[m] = float(v.mean())
                if multi:
                    lo = hi = math.nan
                    if v.size > 1:
                        half = float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1))
                        half /= math.sqrt(v.size)
                        # The mean's interval, within what the metric can be.
                        top = 1.0 if m == "pos_final" else math.inf
                        if m in ("t50", "t90", "expected_time_to_find"):
                            top = self.horizon
                        lo, hi = max(row[m] - half, 0.0), min(row[m] + half, top)
                    spread[f"{m}_lo"], spread[f"{m}_hi"] = lo, hi
            row["runs"] = len(s.results)
            row["t50_reached"] = s.reached("t50")
            row["t90_reached"] = s.reached("t90")
            rows.append({**row, **spread})
        return rows

    def winners(self) -> dict[str, tuple[list[str], float, str | None, float | None]]:
        """Per judged metric: (the best strategies, tied; their value; the best of the
        rest and its value, or None when all tie)."""
        rows = self.rows()
        out: dict[str, tuple[list[str], float, str | None, float | None]] = {}
        for m in JUDGED:
            sign = -1.0 if METRICS[m] else 1.0
            ranked = sorted(rows, key=lambda r: sign * r[m])
            best = ranked[0][m]
            tol = 1e-9 * max(1.0, abs(best))
            tied = [r["strategy"] for r in ranked if abs(r[m] - best) <= tol]
            rest = [r for r in ranked if abs(r[m] - best) > tol]
            out[m] = (
                tied,
                best,
                rest[0]["strategy"] if rest else None,
                rest[0][m] if rest else None,
            )
        return out

    def koopman(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Random-search POS ``1 - exp(-sum_i W_i v_i t / A)`` (uniform prior)."""
        return 1.0 - np.exp(-float(np.sum(self.widths * self.speeds)) * t / self.area)

    def perfect_sweep(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """POS of a sweep that clears an area ``sum_i W_i v_i t`` of the densest cells."""
        dens = np.sort(self.prior[self.prior > 0])[::-1]
        if dens.size == 0:
            return np.zeros_like(t)
        cell_area = self.area / dens.size
        mass = np.concatenate([[0.0], np.cumsum(dens)]) / dens.sum()
        cells = np.clip(float(np.sum(self.widths * self.speeds)) * t / cell_area, 0, dens.size)
        return np.interp(cells, np.arange(dens.size + 1), mass)


def _strategy_names(strategies: Sequence[str] | None) -> list[str]:
    names = list(DEFAULT_STRATEGIES if strategies is None else strategies)
    if not names:
        raise ValueError("strategies: give at least one")
    for n in names:
        if n not in STRATEGIES:
            known = ", ".join(repr(k) for k in STRATEGIES)
            raise ValueError(f"strategies: {n!r} is not one of {known}")
    if len(set(names)) != len(names):
        raise ValueError(f"strategies: {names} names one twice")
    return names


def _variant(
    base: dict[str, Any], sc: Scenario, name: str, replicate: int, horizon: float, seed: int
) -> Scenario:
    data = {k: v for k, v in base.items() if k != "strategy"}
    s = sc.strategy
    strategy: dict[str, Any] = {
        "name": name,
        "tolerance": s.tolerance,
        "target": 0.0,
        "max_time": horizon,
        "dt": s.dt,
        "detection": s.detection,
        "occlusion": s.occlusion,
    }
    if s.max_deploy_steps is not None:
        strategy["max_deploy_steps"] = s.max_deploy_steps
    if s.name == name:
        strategy.update(s.params)
    if getattr(STRATEGIES[name], "randomized", False):
        strategy["seed"] = seed + replicate
    data["strategy"] = strategy
    if sc.name:
        data["name"] = f"{sc.name}-{name}"
    return from_dict(data, base_dir=sc._base_dir)


def _with_speed(data: dict[str, Any], speed: float | None, n_agents: int) -> dict[str, Any]:
    if speed is None:
        return data
    data = dict(data)
    control = dict(data.get("control", {}))
    data["control"] = {"law": "saturated", "gain": control.get("gain", 0.5), "max_speed": speed}
    data["agents"] = [
        {k: v for k, v in a.items() if k not in ("speed", "max_speed")} for a in data["agents"]
    ]
    return data


def compare(
    scenario: Scenario | str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    strategies: Sequence[str] | None = None,
    replicates: int = 1,
    speed: float | None = None,
    horizon: float | None = None,
    seed: int = 0,
    figures: bool = True,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Comparison:
    """Run each strategy on the scenario's team; with ``out``, write the comparison.

    Parameters
    ----------
    scenario : Scenario or path
    out : path, optional
        Folder for compare.csv, compare.png, compare.md and one run folder per
        strategy (replicate 0), written atomically.
    strategies : sequence of str, optional
        Registered strategy names (default :data:`DEFAULT_STRATEGIES`). A strategy
        named in the scenario keeps the scenario's parameters.
    replicates : int, default 1
        Runs of each randomized strategy (seeds ``seed``, ``seed + 1``, ...);
        deterministic ones run once.
    speed : float, optional
        Every agent's top speed: the control law becomes ``saturated`` with this
        ``max_speed`` for every strategy. Needed when the scenario's law has no
        speed limit (the baselines move at a speed).
    horizon : float, optional
        Time every run searches until (default: the scenario's ``max_time``).
    seed : int, default 0
    figures : bool, default True
        Also the standard figures in each run folder (compare.png is always drawn).
    overwrite : bool, default False
    progress : callable, optional
        Called with a line of text as each run finishes.

    Returns
    -------
    Comparison

    Raises
    ------
    ValueError
        On a bad argument, or a scenario without a speed limit and no ``speed``.
    FileExistsError
        If ``out`` holds an earlier comparison and ``overwrite`` is False.
    OutputError
        If ``out`` is a folder gvsearch may not write (see
        :func:`gvsearch._io.prepare_output`): the working folder or a parent, a link,
        a file, a folder holding files gvsearch did not write.
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    names = _strategy_names(strategies)
    if isinstance(replicates, bool) or not isinstance(replicates, int) or replicates < 1:
        raise ValueError(f"replicates must be a positive integer, got {replicates!r}")
    if speed is not None and not (isinstance(speed, int | float) and 0 < speed < math.inf):
        raise ValueError(f"speed must be a positive number, got {speed!r}")
    t_end = sc.strategy.max_time if horizon is None else horizon
    if not (isinstance(t_end, int | float) and 0 < t_end < math.inf):
        raise ValueError(f"horizon must be a positive number, got {horizon!r}")
    # The rules of every gvsearch output folder, checked before any work.
    target = None if out is None else prepare_output(out, overwrite=overwrite, kind="compare")
    n_agents = len(sc.agent_list())
    base = _with_speed(sc.resolved().model_dump(mode="json"), speed, n_agents)
    limit = from_dict(base, base_dir=sc._base_dir).control_law().speed_limit(n_agents)
    if limit is None:
        raise ValueError(
            f"the scenario's control law ({sc.control.law}) has no speed limit and the "
            "baselines move at a speed: give speed (--speed), or use a saturated or "
            "constant_speed law"
        )
    # Each run folder's figures are drawn aside while the next runs simulate.
    with FiguresAside() as aside:
        drawing = aside if target is not None and figures else None
        runs = _run_all(sc, base, names, replicates, float(t_end), seed, progress, drawing)
        cmp = _comparison(sc, runs, float(t_end), limit)
        if target is not None:
            with (
                output_lock(target),
                atomic_directory(target, overwrite=overwrite, kind="compare") as tmp,
            ):
                _write_csv(tmp / "compare.csv", cmp.rows())
                (tmp / "compare.md").write_text(_markdown(cmp, sc, speed), encoding="utf-8")
                plot_comparison(cmp, tmp / "compare.png")
                token = FIGURE_DRAWER.set(aside.drawer)
                try:
                    for sr in runs:
                        write_run(sr.results[0], sr.scenario, tmp / sr.name, figures=figures)
                finally:
                    FIGURE_DRAWER.reset(token)
    return cmp


def _run_all(
    sc: Scenario,
    base: dict[str, Any],
    names: list[str],
    replicates: int,
    t_end: float,
    seed: int,
    progress: Callable[[str], None] | None,
    aside: FiguresAside | None,
) -> list[StrategyRuns]:
    """Every strategy's runs; each strategy's first run handed to ``aside`` when done."""
    runs = []
    for name in names:
        reps = replicates if getattr(STRATEGIES[name], "randomized", False) else 1
        sr = StrategyRuns(name, _variant(base, sc, name, 0, t_end, seed))
        for k in range(reps):
            variant = sr.scenario if k == 0 else _variant(base, sc, name, k, t_end, seed)
            res = variant.simulation(save_phi="none").run()
            sr.results.append(res)
            if k == 0 and aside is not None:
                aside.submit(res)
            if progress is not None:
                progress(f"{name} #{k}: POS {res.pos_final:.4f}, t90 {res.t90}")
        runs.append(sr)
    return runs


def _comparison(
    sc: Scenario, runs: list[StrategyRuns], t_end: float, limit: NDArray[np.float64]
) -> Comparison:
    """The runs with what their table needs: speeds, sweep widths, area and prior."""
    grid = sc.grid()
    dt = sc.strategy.dt
    widths = np.array([sweep_width(s, float(v), dt) for s, v in zip(sc.sensors(), limit)])
    return Comparison(
        runs=runs,
        horizon=t_end,
        speeds=np.asarray(limit, dtype=np.float64),
        widths=widths,
        area=float(grid.n_cells * grid.cell_volume),
        prior=np.asarray(sc.initial_density(), dtype=np.float64),
    )


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow(
                {k: "" if isinstance(v, float) and math.isnan(v) else v for k, v in row.items()}
            )


def _fmt(v: float, metric: str = "", *, margin: bool = False) -> str:
    if metric == "pos_final":
        if margin and abs(v) < 1e-3:
            return f"{v:.1e}"
        if v >= 1.0 and not margin:
            return "1"
        # Near 1, what separates strategies is the probability of missing.
        return f"1 - {1 - v:.1e}" if v > 0.9999 and not margin else f"{v:.4f}"
    return f"{v:.4f}" if abs(v) < 10 else f"{v:.1f}"


def _markdown(cmp: Comparison, sc: Scenario, speed: float | None) -> str:
    rows = cmp.rows()
    head = ["strategy", *METRICS, "runs"]
    lines = [
        f"# Comparison: {sc.name or 'scenario'}",
        "",
        f"Same team, sensors and time step (dt = {sc.strategy.dt:g}) for every strategy; "
        f"each searches until t = {cmp.horizon:g}. Agent speeds "
        f"{', '.join(f'{v:g}' for v in cmp.speeds)}"
        + (" (set by --speed)" if speed is not None else " (the control law's limits)")
        + f"; sweep widths {', '.join(f'{w:.3g}' for w in cmp.widths)}; "
        f"detection rule {sc.strategy.detection!r}.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in rows:
        cells = [r["strategy"]]
        for m in METRICS:
            text = _fmt(r[m], m)
            if m in ("t50", "t90") and r[f"{m}_reached"] < r["runs"]:
                text += f" ({r[f'{m}_reached']}/{r['runs']} reached)"
            if f"{m}_lo" in r and not math.isnan(r[f"{m}_lo"]):
                text += f" [{_fmt(r[f'{m}_lo'], m)}, {_fmt(r[f'{m}_hi'], m)}]"
            cells.append(text)
        cells.append(str(r["runs"]))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Winners (the runner-up and the margin):", ""]
    for m, (best, value, second, other) in cmp.winners().items():
        better = "highest" if METRICS[m] else "lowest"
        names = " = ".join(f"**{b}**" for b in best)
        margin = ""
        if second is not None and other is not None:
            margin = (
                f"; next {second} {_fmt(other, m)} (by {_fmt(abs(value - other), m, margin=True)})"
            )
        lines.append(f"- {m} ({better} wins): {names} {_fmt(value, m)}{margin}")
    lines += [
        "",
        "Times t50 / t90 are the first instants POS reached 0.5 / 0.9; a run that never "
        "reached the level counts as the horizon (the count says how many did). "
        "expected_time_to_find is E[min(T, horizon)]; distance is the team's total path "
        "length. Intervals: 95 % over replicates of randomized strategies. Values within "
        "1e-9 of each other tie.",
        "",
    ]
    return "\n".join(lines)


def plot_comparison(cmp: Comparison, path: Path) -> None:
    """compare.png: POS(t) of every strategy, Koopman's random search curve and the
    perfect-sweep curve as references."""
    import matplotlib.pyplot as plt

    from .._io import atomic_write

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    reached = []
    for ax in axes:
        for sr in cmp.runs:
            t = sr.results[0].time
            curves = np.stack([r.pos for r in sr.results])
            # POS is constant between searches: steps, not slopes.
            (line,) = ax.plot(
                t, curves.mean(axis=0), lw=1.8, label=sr.name, drawstyle="steps-post"
            )
            if len(sr.results) > 1:
                ax.fill_between(
                    t,
                    curves.min(axis=0),
                    curves.max(axis=0),
                    color=line.get_color(),
                    alpha=0.2,
                    step="post",
                    label=f"{sr.name}: range of {len(sr.results)} runs",
                )
            if ax is axes[0]:
                reached += [r.time_to_pos(0.99) for r in sr.results]
    done = [t for t in reached if t is not None]
    # The race: twice the time the fastest run takes to POS 0.99.
    zoom = min(cmp.horizon, 2.0 * min(done)) if done else cmp.horizon
    for ax, t_max in zip(axes, (cmp.horizon, zoom)):
        ref = np.linspace(0.0, t_max, 400)
        ax.plot(ref, cmp.koopman(ref), "k--", lw=1.2, label="Koopman random search")
        ax.plot(ref, cmp.perfect_sweep(ref), "k:", lw=1.4, label="perfect sweep (width W)")
        ax.set_xlim(0, t_max)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("time")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("probability of success POS(t)")
    axes[0].set_title(f"up to the horizon t = {cmp.horizon:g}")
    axes[1].set_title("zoom: twice the fastest time to POS 0.99")
    axes[1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
