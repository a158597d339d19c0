"""The report page: one HTML file with its styles and Plotly's script inlined."""

from __future__ import annotations

import html
import json
from collections.abc import Iterable, Sequence
from typing import Any

__all__ = ["Page", "fmt", "table"]

_CSS = """
:root { color-scheme: light; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
       color: #222; background: #fafafa; }
main { max-width: 1180px; margin: 0 auto; padding: 1.5rem 2rem 4rem; }
h1 { font-size: 1.7rem; margin: 0.2rem 0 0.3rem; }
h2 { font-size: 1.25rem; margin: 2.2rem 0 0.6rem; border-bottom: 1px solid #ddd;
     padding-bottom: 0.2rem; }
p.meta { color: #666; margin: 0 0 1rem; font-size: 0.9rem; }
.cards { display: flex; flex-wrap: wrap; gap: 0.8rem; margin: 1rem 0; }
.card { background: white; border: 1px solid #e2e2e2; border-radius: 8px;
        padding: 0.6rem 1rem; min-width: 8.5rem; }
.card .value { font-size: 1.5rem; font-weight: 600; }
.card .label { color: #666; font-size: 0.85rem; }
table { border-collapse: collapse; background: white; font-size: 0.92rem; }
th, td { border: 1px solid #e2e2e2; padding: 0.35rem 0.7rem; text-align: right; }
th { background: #f0f0f0; }
td.text, th.text { text-align: left; }
.swatch { display: inline-block; width: 0.9em; height: 0.9em; border-radius: 50%;
          vertical-align: -0.1em; margin-right: 0.4em; border: 1px solid #333; }
.figure { background: white; border: 1px solid #e2e2e2; border-radius: 8px; margin: 1rem 0;
          padding: 0.3rem; }
.note { color: #555; font-size: 0.9rem; }
.slider { display: flex; align-items: center; gap: 0.8rem; padding: 0.3rem 1rem 0.8rem; }
.slider input { flex: 1; }
.slider button { font-size: 1rem; width: 2.6rem; }
.slider output { min-width: 22rem; font-variant-numeric: tabular-nums; }
"""

# Redraws an animated figure from its frames (see _figures.Animated) when the slider
# moves: the density and cells of that instant, trails up to it, the agents there.
_SLIDER_JS = """
function gvBytes(s) {
  const b = atob(s), u = new Uint8Array(b.length);
  for (let i = 0; i < b.length; i++) u[i] = b.charCodeAt(i);
  return u;
}
function gvFloats(s) { return new Float32Array(gvBytes(s).buffer); }
function gvSlider(name) {
  const gd = document.getElementById("fig-" + name);
  const F = JSON.parse(document.getElementById("frames-" + name).textContent);
  const slider = document.getElementById("slider-" + name);
  const out = document.getElementById("label-" + name);
  const play = document.getElementById("play-" + name);
  const pos = gvFloats(F.positions), n = F.n_agents;
  const levels = F.density ? F.density.levels.map(function (s) {
    const u = gvBytes(s), ny = F.density.shape[0], nx = F.density.shape[1], rows = [];
    for (let r = 0; r < ny; r++) rows.push(Array.from(u.subarray(r * nx, (r + 1) * nx)));
    return rows;
  }) : null;
  const cells = F.cells ? F.cells.points.map(function (s) {
    const p = gvFloats(s), x = [], y = [];
    for (let k = 0; k < p.length; k += 2) {
      x.push(isNaN(p[k]) ? null : p[k]); y.push(isNaN(p[k + 1]) ? null : p[k + 1]);
    }
    return [x, y];
  }) : null;
  function show(k) {
    const i = F.index[k], data = gd.data.map(function (t) { return Object.assign({}, t); });
    if (levels) data[F.density.trace].z = levels[F.density.level[k]];
    if (cells) { data[F.cells.trace].x = cells[k][0]; data[F.cells.trace].y = cells[k][1]; }
    const ax = [], ay = [];
    for (let a = 0; a < n; a++) {
      const tx = [], ty = [];
      for (let j = 0; j <= i; j++) {
        tx.push(pos[(j * n + a) * 2]); ty.push(pos[(j * n + a) * 2 + 1]);
      }
      data[F.trails[a]].x = tx; data[F.trails[a]].y = ty;
      ax.push(tx[i]); ay.push(ty[i]);
    }
    data[F.agents].x = ax; data[F.agents].y = ay;
    const title = Object.assign({}, gd.layout.title, {text: F.titles[k]});
    const layout = Object.assign({}, gd.layout, {title: title});
    out.textContent = F.titles[k];
    return Plotly.react(gd, data, layout);
  }
  let timer = null;
  function stop() { clearInterval(timer); timer = null; play.textContent = "\u25b6"; }
  slider.addEventListener("input", function () { show(+slider.value); });
  play.addEventListener("click", function () {
    if (timer) { stop(); return; }
    if (+slider.value >= +slider.max) slider.value = 0;
    play.textContent = "\u275a\u275a";
    timer = setInterval(function () {
      if (+slider.value >= +slider.max) { stop(); return; }
      slider.value = +slider.value + 1; show(+slider.value);
    }, 250);
  });
}
"""


def fmt(value: Any, spec: str = ".3g", none: str = "—") -> str:
    """A number for a table or card; None and NaN as ``none``."""
    if value is None:
        return none
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    return none if x != x else format(x, spec)


def table(header: Sequence[str], rows: Iterable[Sequence[Any]], *, text_columns: int = 1) -> str:
    """An HTML table; the first ``text_columns`` columns are left-aligned text, and
    cells are escaped unless given as ``Markup``."""

    def cell(tag: str, i: int, value: Any) -> str:
        cls = ' class="text"' if i < text_columns else ""
        body = value.html if isinstance(value, Markup) else html.escape(str(value))
        return f"<{tag}{cls}>{body}</{tag}>"

    head = "".join(cell("th", i, h) for i, h in enumerate(header))
    body = "".join(
        "<tr>" + "".join(cell("td", i, v) for i, v in enumerate(r)) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


class Markup:
    """HTML that :func:`table` puts in as it is (made here, never from file contents)."""

    def __init__(self, html_text: str) -> None:
        self.html = html_text


def swatch(color: str, text: str) -> Markup:
    return Markup(f'<span class="swatch" style="background:{color}"></span>{html.escape(text)}')


class Page:
    """Sections of a report, rendered into one self-contained HTML document."""

    def __init__(self, title: str, meta: str) -> None:
        self.title = title
        self.meta = meta
        self.parts: list[str] = []

    def heading(self, text: str) -> None:
        self.parts.append(f"<h2>{html.escape(text)}</h2>")

    def paragraph(self, text: str, *, cls: str = "") -> None:
        attr = f' class="{cls}"' if cls else ""
        self.parts.append(f"<p{attr}>{html.escape(text)}</p>")

    def raw(self, html_text: str) -> None:
        self.parts.append(html_text)

    def cards(self, items: Sequence[tuple[str, str]]) -> None:
        cards = "".join(
            f'<div class="card"><div class="value">{html.escape(v)}</div>'
            f'<div class="label">{html.escape(k)}</div></div>'
            for k, v in items
        )
        self.parts.append(f'<div class="cards">{cards}</div>')

    def figure(self, name: str, fig: Any) -> None:
        """A Plotly figure in a ``div`` with id ``fig-NAME`` and ``data-figure="NAME"``;
        an :class:`~._figures.Animated` one gets a time slider ``slider-NAME`` below."""
        import plotly.io as pio

        from ._figures import Animated

        frames = fig.frames if isinstance(fig, Animated) else None
        fig = fig.figure if isinstance(fig, Animated) else fig
        div = pio.to_html(
            fig,
            full_html=False,
            include_plotlyjs=False,
            div_id=f"fig-{name}",
            config={"displaylogo": False, "responsive": True},
        )
        slider = ""
        if frames is not None:
            last = len(frames["index"]) - 1
            # "</" cannot end the script early: JSON escapes it as "<\\/".
            payload = json.dumps(frames, separators=(",", ":")).replace("</", "<\\/")
            slider = (
                f'<div class="slider"><button type="button" id="play-{name}" '
                f'title="play">\u25b6</button><input type="range" id="slider-{name}" min="0" '
                f'max="{last}" step="1" value="0" aria-label="time"><output id="label-{name}">'
                f"{html.escape(frames['titles'][0])}</output></div>"
                f'<script type="application/json" id="frames-{name}">{payload}</script>'
                f'<script>gvSlider("{name}");</script>'
            )
        self.parts.append(
            f'<div class="figure" data-figure="{html.escape(name)}">{div}{slider}</div>'
        )

    def render(self) -> str:
        from plotly.offline import get_plotlyjs

        title = html.escape(self.title)
        # Plotly's bundle never holds "</script>", so it can go in as it is.
        return (
            "<!DOCTYPE html>\n"
            '<html lang="en"><head><meta charset="utf-8">\n'
            '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{title}</title>\n"
            f'<meta name="generator" content="gvsearch report">\n'
            f"<style>{_CSS}</style>\n"
            f'<script type="text/javascript">{get_plotlyjs()}</script>\n'
            f"<script>{_SLIDER_JS}</script>\n"
            "</head><body><main>\n"
            f'<h1>{title}</h1>\n<p class="meta">{html.escape(self.meta)}</p>\n'
            + "\n".join(self.parts)
            + "\n</main></body></html>\n"
        )
