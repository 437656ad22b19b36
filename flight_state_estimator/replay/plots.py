"""Cheap plots for the replay's report: panels drawn straight onto a matplotlib Agg figure.

matplotlib's Axes cost far more than the data they show: for the report's 39 panels,
creating the ticks and their labels, placing the titles and labels by measuring every
tick label, and choosing the legends' places took about 2 s of CPU, whatever the
number of points. Here a :class:`Sheet` is one Agg figure with no Axes: each
:class:`Panel` is a box in figure pixels, its data are mapped to pixels with numpy and
drawn as a few artists (lines, markers, filled bands, a frame, ticks, grid lines and
labels, each panel's ticks and grid one artist), clipped to the box. The same figures
cost about a sixth. Every series is thinned to at most ``MAX_POINTS`` points first (a
panel is about 400 pixels wide).

Only the object API of matplotlib with the Agg canvas is used (no pyplot, no display,
no layout engine).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

DPI = 90
"""Pixels per inch of the PNGs."""
MAX_POINTS = 1500
"""Points per series at most (evenly thinned beyond)."""

_PT = DPI / 72.0  # pixels per point
_CHAR_W = 0.56  # mean advance of a DejaVu Sans character, in font sizes (for the legends)
_GRID = "#b0b0b0"


def thin(*arrays: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, ...]:
    """Every k-th row of each array (the same rows), at most ``max_points``, the last kept."""
    n = len(arrays[0])
    if n <= max_points:
        return arrays
    idx = np.unique(np.r_[np.arange(0, n, math.ceil(n / max_points)), n - 1])
    return tuple(np.asarray(a)[idx] for a in arrays)


def nice_ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    """About ``n`` round tick values inside [lo, hi] (steps 1, 2, 2.5, 5 x 10^k)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(n, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw * 0.999)
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    return [k * step for k in range(first, last + 1)]


def tick_labels(ticks: Sequence[float]) -> list[str]:
    """Labels with as few decimals as tell the ticks apart (%g beyond 1e5 or below 1e-4)."""
    if not ticks:
        return []
    big = max(abs(v) for v in ticks)
    step = min((b - a for a, b in itertools.pairwise(ticks)), default=big or 1.0)
    if big >= 1e5 or (0 < step < 1e-4):
        return [f"{v:.3g}" for v in ticks]
    for d in range(0, 9):
        if all(abs(round(v, d) - v) <= 1e-9 * max(step, 1e-300) for v in ticks):
            break
    return [f"{v:.{d}f}".replace("-", "\u2212") if abs(v) >= 0.5 * 10.0**-d
            else f"{0:.{d}f}" for v in ticks]


class Sheet:
    """One PNG: a grid of panels (``rows`` x ``cols``) on an Agg figure, titled.

    The geometry is that of matplotlib's subplots with fixed margins (left 6 %, right
    1.5 %, bottom 0.55 in, top 0.95 in, gaps 25 % of a panel's width and 42 % of a
    2.6 in row's height). Panels share the x range :meth:`set_xlim` gives; only the
    bottom row shows the x tick labels.
    """

    def __init__(self, rows: int, cols: int, title: str, width: float = 14.0,
                 row_h: float = 2.6) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        height = row_h * rows + 1.2
        self.fig = Figure(figsize=(width, height), dpi=DPI)
        FigureCanvasAgg(self.fig)
        W, H = width * DPI, height * DPI
        left, right = 0.06 * W, 0.985 * W
        bottom, top = 0.55 * DPI, H - 0.95 * DPI
        wspace, hspace = 0.25, 0.42 * 2.6 / row_h
        pw = (right - left) / (cols + (cols - 1) * wspace)
        ph = (top - bottom) / (rows + (rows - 1) * hspace)
        self.panels = [[Panel(self, left + c * pw * (1 + wspace),
                              top - ph - r * ph * (1 + hspace), pw, ph, r == rows - 1)
                        for c in range(cols)] for r in range(rows)]
        self.xlim = (0.0, 1.0)
        self.text(W / 2, H - 0.35 * DPI, title, size=12, ha="center", va="center")

    @property
    def flat(self) -> list[Panel]:
        return [p for row in self.panels for p in row]

    def set_xlim(self, lo: float, hi: float) -> None:
        if not (math.isfinite(lo) and math.isfinite(hi)):
            lo, hi = 0.0, 1.0
        if hi <= lo:
            lo, hi = lo - 0.5, lo + 0.5
        self.xlim = (lo, hi)

    def text(self, x: float, y: float, s: str, size: float = 9.0, ha: str = "left",
             va: str = "baseline", rotation: float = 0.0, zorder: float = 3.0) -> None:
        from matplotlib.text import Text

        self.fig.add_artist(Text(x, y, s, fontsize=size, ha=ha, va=va, rotation=rotation,
                                 zorder=zorder, transform=_identity()))

    def save(self, path: Path) -> None:
        for p in self.flat:
            p.draw()
        self.fig.savefig(path, dpi=DPI)


class Panel:
    """A plotting box in figure pixels: series are kept in data units until
    :meth:`draw` (called by Sheet.save) maps them to pixels and adds their artists."""

    def __init__(self, sheet: Sheet, x0: float, y0: float, w: float, h: float,
                 bottom: bool) -> None:
        self.sheet = sheet
        self.box = (x0, y0, w, h)
        self.bottom = bottom
        self.items: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []
        self.ylim: tuple[float, float] | None = None
        self.log = False
        self.title = ""
        self.ylabel = ""
        self.xlabel = ""
        self.legend = False

    # -------------------------------------------------------------- contents
    def line(self, x: Any, y: Any, color: str = "C0", lw: float = 1.0, ls: str = "-",
             label: str | None = None) -> None:
        x, y = thin(np.asarray(x, float), np.asarray(y, float))
        self.items.append(("line", (x, y), {"color": color, "lw": lw, "ls": ls, "label": label}))

    def points(self, x: Any, y: Any, color: str = "C0", size: float = 2.0, marker: str = ".",
               label: str | None = None, max_points: int = MAX_POINTS) -> None:
        x, y = thin(np.asarray(x, float), np.asarray(y, float), max_points=max_points)
        self.items.append(("points", (x, y), {"color": color, "size": size, "marker": marker,
                                              "label": label}))

    def band(self, x: Any, lo: Any, hi: Any, color: str = "C0", alpha: float = 0.2,
             label: str | None = None) -> None:
        x, lo, hi = thin(np.asarray(x, float), np.asarray(lo, float), np.asarray(hi, float))
        self.items.append(("band", (x, lo, hi), {"color": color, "alpha": alpha,
                                                 "label": label}))

    def hline(self, y: float, color: str = "k", lw: float = 1.0, ls: str = "-",
              label: str | None = None) -> None:
        self.items.append(("hline", (float(y),), {"color": color, "lw": lw, "ls": ls,
                                                  "label": label}))

    def set_ylim(self, lo: float, hi: float) -> None:
        self.ylim = (float(lo), float(hi))

    def set_labels(self, title: str = "", ylabel: str = "", xlabel: str = "",
                   legend: bool = False) -> None:
        self.title, self.ylabel, self.xlabel, self.legend = title, ylabel, xlabel, legend

    # ----------------------------------------------------------------- drawing
    def _auto_ylim(self) -> tuple[float, float]:
        vals = []
        for kind, args, _ in self.items:
            for a in (args[1:] if kind != "hline" else args):
                a = np.asarray(a, float).ravel()
                a = a[np.isfinite(a)]
                if self.log:
                    a = a[a > 0]
                if a.size:
                    vals.append((a.min(), a.max()))
        if not vals:
            return (0.1, 10.0) if self.log else (0.0, 1.0)
        lo, hi = min(v[0] for v in vals), max(v[1] for v in vals)
        if self.log:
            llo, lhi = math.log10(lo), math.log10(hi)
            pad = 0.05 * max(lhi - llo, 0.5)
            return 10 ** (llo - pad), 10 ** (lhi + pad)
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 1e-3
        return lo - pad, hi + pad

    def draw(self) -> None:
        from matplotlib.lines import Line2D
        from matplotlib.patches import Polygon, Rectangle
        from matplotlib.transforms import Bbox

        fig = self.sheet.fig
        ident = _identity()
        x0, y0, w, h = self.box
        xlo, xhi = self.sheet.xlim
        ylo, yhi = self.ylim if self.ylim is not None else self._auto_ylim()
        if not (math.isfinite(ylo) and math.isfinite(yhi)) or yhi <= ylo:
            ylo, yhi = (ylo - 0.5, ylo + 0.5) if math.isfinite(ylo) else (0.0, 1.0)
        if self.log:
            ylo, yhi = max(ylo, 1e-300), max(yhi, ylo * 10)
        ty = math.log10 if self.log else float
        fy0, fy1 = ty(ylo), ty(yhi)
        sx, sy = w / (xhi - xlo), h / (fy1 - fy0)

        def px(x: np.ndarray) -> np.ndarray:
            return x0 + (x - xlo) * sx

        def py(y: np.ndarray) -> np.ndarray:
            if self.log:
                with np.errstate(divide="ignore", invalid="ignore"):
                    y = np.log10(np.where(y > 0, y, np.nan))
            return y0 + (y - fy0) * sy

        clip = Bbox.from_bounds(x0, y0, w, h)
        # grid and ticks (one artist each)
        xt = nice_ticks(xlo, xhi, 6)
        if self.log:
            yt = [10.0**k for k in range(math.ceil(fy0 - 1e-9), math.floor(fy1 + 1e-9) + 1)]
            while len(yt) > 6:
                yt = yt[::2]
        else:
            yt = nice_ticks(ylo, yhi, 4)
        xs, ys = px(np.array(xt, float)), py(np.array(yt, float))
        gx = [v for x in xs.tolist() for v in (x, x, math.nan)]
        gy = [v for y in ys.tolist() for v in (y, y, math.nan)]
        grid_x = gx + [v for _ in ys.tolist() for v in (x0, x0 + w, math.nan)]
        grid_y = [v for _ in xs.tolist() for v in (y0, y0 + h, math.nan)] + gy
        fig.add_artist(Line2D(grid_x, grid_y, color=_GRID, alpha=0.3, lw=0.8, zorder=0.5,
                              transform=ident))
        tl = 3.5 * _PT
        tick_x = gx + [v for _ in ys.tolist() for v in (x0 - tl, x0, math.nan)]
        tick_y = [v for _ in xs.tolist() for v in (y0 - tl, y0, math.nan)] + gy
        fig.add_artist(Line2D(tick_x, tick_y, color="black", lw=0.8, transform=ident))
        # contents, clipped to the box
        handles: list[tuple[str, str, dict[str, Any]]] = []
        for kind, args, kw in self.items:
            label = kw.get("label")
            if kind == "band":
                x, lo, hi = args
                good = np.isfinite(lo) & np.isfinite(hi)
                x, lo, hi = x[good], lo[good], hi[good]
                if x.size:
                    xy = np.column_stack([px(np.r_[x, x[::-1]]), py(np.r_[hi, lo[::-1]])])
                    art = Polygon(xy, closed=True, facecolor=kw["color"], alpha=kw["alpha"],
                                  lw=0, transform=ident)
                    art.set_clip_box(clip)
                    fig.add_artist(art)
            elif kind == "hline":
                (y,) = args
                art = Line2D([x0, x0 + w], [py(np.array([y]))[0]] * 2, color=kw["color"],
                             lw=kw["lw"], ls=kw["ls"], transform=ident)
                art.set_clip_box(clip)
                fig.add_artist(art)
            else:
                x, y = args
                if kind == "line":
                    art = Line2D(px(x), py(y), color=kw["color"], lw=kw["lw"], ls=kw["ls"],
                                 transform=ident)
                else:
                    art = Line2D(px(x), py(y), ls="none", marker=kw["marker"],
                                 ms=kw["size"], color=kw["color"], transform=ident)
                art.set_clip_box(clip)
                fig.add_artist(art)
            if label:
                handles.append((kind, label, kw))
        fig.add_artist(Rectangle((x0, y0), w, h, fill=False, lw=0.8, edgecolor="black",
                                 zorder=2.5, transform=ident))
        # labels
        text = self.sheet.text
        ylabels = (["10" + _superscript(round(math.log10(v))) for v in yt] if self.log
                   else tick_labels(yt))
        for y, s in zip(ys.tolist(), ylabels, strict=True):
            text(x0 - tl - 2, y, s, ha="right", va="center")
        if self.bottom:
            for x, s in zip(xs.tolist(), tick_labels(xt), strict=True):
                text(x, y0 - tl - 2, s, ha="center", va="top")
            if self.xlabel:
                text(x0 + w / 2, y0 - tl - 15 * _PT, self.xlabel, size=10, ha="center",
                     va="top")
        if self.title:
            text(x0 + w / 2, y0 + h + 6 * _PT, self.title, size=10, ha="center",
                 va="baseline")
        if self.ylabel:
            widest = max((len(s) for s in ylabels), default=1)
            text(x0 - tl - 6 - widest * _CHAR_W * 9 * _PT, y0 + h / 2, self.ylabel, size=10,
                 ha="right", va="center", rotation=90)
        if self.legend and handles:
            self._legend(handles)

    def _legend(self, handles: list[tuple[str, str, dict[str, Any]]]) -> None:
        """The legend in the upper right corner: a sample of each labelled series."""
        from matplotlib.lines import Line2D
        from matplotlib.patches import Rectangle

        fig = self.sheet.fig
        ident = _identity()
        x0, y0, w, h = self.box
        size = 8 * _PT
        row = 1.45 * size
        sample = 2.0 * size
        width = sample + 0.6 * size + max(len(lb) for _, lb, _ in handles) * _CHAR_W * size
        height = row * len(handles) + 0.5 * size
        bx, by = x0 + w - width - 0.8 * size, y0 + h - height - 0.5 * size
        fig.add_artist(Rectangle((bx, by), width + 0.4 * size, height, facecolor="white",
                                 edgecolor="0.8", alpha=0.8, lw=0.8, zorder=5,
                                 transform=ident))
        for i, (kind, label, kw) in enumerate(handles):
            cy = by + height - 0.25 * size - row * (i + 0.5)
            sx = bx + 0.3 * size
            if kind == "band":
                fig.add_artist(Rectangle((sx, cy - 0.35 * size), sample, 0.7 * size,
                                         facecolor=kw["color"], alpha=kw["alpha"], lw=0,
                                         zorder=6, transform=ident))
            elif kind == "points":
                fig.add_artist(Line2D([sx + sample / 2], [cy], ls="none", marker=kw["marker"],
                                      ms=max(kw["size"], 4.0), color=kw["color"],
                                      zorder=6, transform=ident))
            else:
                fig.add_artist(Line2D([sx, sx + sample], [cy, cy], color=kw["color"],
                                      lw=kw["lw"], ls=kw["ls"], zorder=6, transform=ident))
            self.sheet.text(sx + sample + 0.4 * size, cy, label, size=8, ha="left",
                            va="center", zorder=6)


_SUP = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076"
                     "\u2077\u2078\u2079")


def _superscript(k: int) -> str:
    return str(k).translate(_SUP)


def _identity() -> Any:
    from matplotlib.transforms import IdentityTransform

    return IdentityTransform()
