"""The report of ``replay --method oem``: report.html with the fit's tables and plots.

The verdict, the instrument errors (the fit's estimate, its sigma, the Cramer-Rao bound
and the coloured-residual one's ratio to it, the IMU noise's and the process noise's
shares beside the filter pass's estimate and sigma), the model-error level, the initial
states of every segment, the residuals per channel (RMS, the noise estimated, lag-1
autocorrelation as measured and as the model-error level predicts it), and three plots:
measured and simulated outputs (oem_outputs.png), the residual time histories
(oem_residuals.png) and their autocorrelation (oem_autocorr.png).
Engineering units as the filter's report (report.py); the data files stay SI.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.names import ERROR_NAMES, OUTPUT_NAMES, UNITS
from ..core.oem import autocorrelation, residual_series
from .outdir import REPORT_NAME
from .report import _CSS, DPI, ENG, _figure, _save

if TYPE_CHECKING:
    from ..core.oem import OemFit
    from .pipeline import ReplayResult

MAX_LAG_S = 5.0
"""Autocorrelation plotted up to this lag (s), or a fifth of the shortest segment."""
PLOT_POINTS = 4000
"""Time-history points per channel and segment at most (evenly decimated)."""


def _eng(name: str) -> tuple[float, str]:
    return ENG.get(name, (1.0, UNITS.get(name, "")))


def _f(x: Any, digits: int = 4) -> str:
    if x is None or not isinstance(x, int | float) or not math.isfinite(float(x)):
        return "–"
    return f"{float(x):.{digits}g}"


def render_report(out_dir: str | Path, result: ReplayResult) -> list[str]:
    """Write report.html and its PNGs into out_dir; the files written."""
    out = Path(out_dir)
    fit = result.oem
    files = [_outputs_plot(out, fit), _residual_plot(out, fit), _autocorr_plot(out, fit)]
    (out / REPORT_NAME).write_text(_html(result, files), encoding="utf-8")
    return [*files, REPORT_NAME]


def _segments(fit: OemFit) -> list[dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    return [residual_series(fit, s) for s in range(len(fit.segments))]


def _thin(n: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / PLOT_POINTS)))


def _outputs_plot(out: Path, fit: OemFit) -> str:
    """Measured (corrected as the fit corrects them) and simulated outputs per channel."""
    fig, axes = _figure(len(OUTPUT_NAMES), 1, row_h=1.9)
    offset = 0.0
    for s, series in enumerate(_segments(fit)):
        t0 = float(fit.segments[s].t_imu[0])
        for ch, (t, y, r) in series.items():
            k, unit = _eng(OUTPUT_NAMES[ch])
            sl = _thin(t.size)
            ax = axes[ch, 0]
            ax.plot(t[sl] - t0 + offset, y[sl] * k, ".", ms=1.5, color="0.55",
                    label="measured" if s == 0 else None)
            ax.plot(t[sl] - t0 + offset, (y[sl] - r[sl]) * k, "-", lw=0.9, color="C0",
                    label="output-error model" if s == 0 else None)
            ax.set_ylabel(f"{OUTPUT_NAMES[ch]} ({unit})")
        offset += float(fit.segments[s].t_imu[-1]) - t0
        if s + 1 < len(fit.segments):
            for ax in axes[:, 0]:
                ax.axvline(offset, color="k", lw=0.6, ls=":")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time from the segment's start, segments end to end (s)")
    fig.suptitle("Measured outputs and the output-error model's simulation", fontsize=10)
    _save(fig, out / "oem_outputs.png")
    return "oem_outputs.png"


def _residual_plot(out: Path, fit: OemFit) -> str:
    """Residual time histories with the +-2 sigma of the estimated noise."""
    fig, axes = _figure(len(OUTPUT_NAMES), 1, row_h=1.6)
    offset = 0.0
    for s, series in enumerate(_segments(fit)):
        t0 = float(fit.segments[s].t_imu[0])
        for ch, (t, _, r) in series.items():
            k, unit = _eng(OUTPUT_NAMES[ch])
            sl = _thin(t.size)
            ax = axes[ch, 0]
            ax.plot(t[sl] - t0 + offset, r[sl] * k, "-", lw=0.6, color="C3")
            sd = 2.0 * math.sqrt(fit.R[ch]) * k
            ax.axhline(sd, color="0.5", lw=0.6, ls="--")
            ax.axhline(-sd, color="0.5", lw=0.6, ls="--")
            ax.set_ylabel(f"{OUTPUT_NAMES[ch]} ({unit})")
        offset += float(fit.segments[s].t_imu[-1]) - t0
    axes[-1, 0].set_xlabel("time from the segment's start, segments end to end (s)")
    fig.suptitle("Residuals (measured - model); dashed: +-2 sigma of the noise estimated",
                 fontsize=10)
    _save(fig, out / "oem_residuals.png")
    return "oem_residuals.png"


def _autocorr_plot(out: Path, fit: OemFit) -> str:
    """Residual autocorrelation per channel (within segments, averaged by samples)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14.0, 6.5), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3, squeeze=False)
    fig.subplots_adjust(left=0.06, right=0.985, bottom=0.09, top=0.9, wspace=0.25, hspace=0.35)
    segs = _segments(fit)
    for ch, name in enumerate(OUTPUT_NAMES):
        ax = axes.flat[ch]
        acc, dt, n_all = None, math.nan, 0
        for series in segs:
            if ch not in series:
                continue
            t, _, r = series[ch]
            if t.size < 4:
                continue
            dt = float(np.median(np.diff(t)))
            lag = max(2, min(int(MAX_LAG_S / dt), t.size // 5))
            rho = autocorrelation(r, lag) * r.size
            acc = rho if acc is None else acc[: rho.size] + rho[: acc.size]
            n_all += r.size
        if acc is None:
            ax.set_title(f"{name}: no data", fontsize=9)
            continue
        rho = acc / n_all
        lags = np.arange(rho.size) * dt
        ax.plot(lags, rho, "-", lw=1.0, color="C0")
        band = 1.96 / math.sqrt(n_all)
        ax.axhspan(-band, band, color="0.85")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(f"{name}: lag-1 {fit.lag1[ch]:.2f}", fontsize=9)
        ax.set_xlabel("lag (s)")
    fig.suptitle("Residual autocorrelation (grey: 95 % band of white residuals)", fontsize=10)
    _save(fig, out / "oem_autocorr.png")
    return "oem_autocorr.png"


def _row(cells: Sequence[str], cls: str = "") -> str:
    c = f" class='{cls}'" if cls else ""
    return f"<tr{c}><td class='l'>{cells[0]}</td>" + "".join(
        f"<td>{x}</td>" for x in cells[1:]) + "</tr>"


def _head(cells: Sequence[str]) -> str:
    return "<tr><th class='l'>" + cells[0] + "</th>" + "".join(
        f"<th>{html.escape(x)}</th>" for x in cells[1:]) + "</tr>"


def _error_table(s: Mapping[str, Any]) -> str:
    o = s["oem"]
    fr = s["filter_result"]
    est = set(o["estimated_errors"])
    truth = s.get("truth", {})
    cols = ["error", "unit", "OEM", "σ", "σ Cramér-Rao", "coloured/CR",
            "σ IMU noise", "σ process noise", "filter", "σ filter", "σ filter/OEM"]
    if truth:
        cols += ["truth", "(OEM-truth)/σ"]
    rows = [_head(cols)]
    for n in ERROR_NAMES:
        k, unit = _eng(n)
        if n not in est:
            rows.append(_row([n, unit, _f(s["final"][n] * k), "held", "", "", "", "", "", "",
                              ""] + (["", ""] if truth else []), "held"))
            continue
        cells = [n, unit, _f(s["final"][n] * k), _f(s["sigma"][n] * k),
                 _f(o["error_sigma_cramer_rao"][n] * k), _f(o["coloured_over_cramer_rao"][n], 3),
                 _f(o["error_sigma_imu_noise"][n] * k),
                 _f(o["error_sigma_process_noise"][n] * k), _f(fr["final"][n] * k),
                 _f(fr["sigma"][n] * k),
                 _f(o["sigma_filter_over_oem"][n], 3)]
        bad = False
        if truth:
            z = s.get("error_sigma", {}).get(n)
            bad = z is not None and abs(z) > 3.0
            cells += [_f(truth.get(n, math.nan) * k), _f(z, 3)]
        rows.append(_row(cells, "bad" if bad else ""))
    return "<table>" + "".join(rows) + "</table>"


def _state_table(s: Mapping[str, Any]) -> str:
    rows = [_head(["segment", "t (s)", "samples", "u0", "v0", "w0", "θ0 (deg)", "φ0 (deg)",
                   "h0"])]
    for seg in s["oem"]["segments"]:
        x = list(seg["x0"].values())
        sd = seg["sigma_x0"]
        k = [1.0, 1.0, 1.0, 180 / math.pi, 180 / math.pi, 1.0]
        rows.append(_row([html.escape(seg["name"]), f"{seg['t_end'] - seg['t_start']:.1f}",
                          str(seg["imu_samples"])]
                         + [f"{_f(x[i] * k[i], 6)} ± {_f(sd[i] * k[i], 2)}" for i in range(6)]))
    return "<table>" + "".join(rows) + "</table>"


def _residual_table(s: Mapping[str, Any]) -> str:
    rows = [_head(["channel", "unit", "samples", "RMS", "noise σ (estimated)",
                   "noise σ (configured)", "lag-1 autocorrelation",
                   "lag-1 at the model-error level"])]
    for n, r in s["oem"]["residuals"].items():
        k, unit = _eng(n)
        rows.append(_row([n, unit, str(r["n"]), _f(None if r["rms"] is None else r["rms"] * k),
                          _f(None if r["noise_sigma"] is None else r["noise_sigma"] * k),
                          _f(r["noise_configured"] * k), _f(r["lag1_autocorrelation"], 3),
                          _f(r["lag1_at_model_error_level"], 3)]))
    return "<table>" + "".join(rows) + "</table>"


def _model_error(s: Mapping[str, Any]) -> str:
    o = s["oem"]
    k, z = o["model_error_level"], o["model_error_significance"]
    text = (f"Model-error level {k:.3g} x process_noise.* (the residuals' lag-1 "
            f"autocovariance {_f(z, 3)} standard errors above white noise's)" if k > 0 else
            f"Model-error level 0: the residuals' lag-1 autocovariance is {_f(z, 3)} "
            "standard errors from white noise's, not enough to add a process-noise share")
    return f"<p>{html.escape(text)}.</p>"


def _verdict(s: Mapping[str, Any]) -> str:
    v = s["verdict"]
    status = v["status"]
    text = {"ok": "Verdict: ok, the estimate can be trusted within its sigmas",
            "suspect": "Verdict: suspect, the sigmas may not cover the error",
            "failed": "Verdict: failed, do not use these numbers"}[status]
    color = {"ok": "#17702b", "suspect": "#8a5a00", "failed": "#b00020"}[status]
    items = "".join(f"<li>[{html.escape(lv)}] {html.escape(r)}</li>"
                    for r, lv in zip(v["reasons"], v["levels"], strict=True))
    return (f"<div style='color:{color};font-size:1.15em'><b>{text}</b></div>"
            + (f"<ul>{items}</ul>" if items else ""))


def _html(result: ReplayResult, files: Sequence[str]) -> str:
    s = result.summary
    o = s["oem"]
    meta = [f"bag {html.escape(str(result.bag))}", f"{s['duration_s']:.1f} s",
            f"{len(o['segments'])} segment(s)", f"{o['parameters']} parameters",
            f"{o['iterations']} iterations, " + ("converged" if o["converged"]
                                                 else "<b>not converged</b>"),
            f"fit {s['timing']['oem_fit_s']:.2f} s", f"start: the {html.escape(s['filter'])} "
            "filter pass"]
    imgs = "".join(f"<p><img src='{f}' alt='{f}'></p>" for f in files)
    return "".join([
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>Output-error fit: {html.escape(Path(str(result.bag)).name)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>Output-error fit: {html.escape(Path(str(result.bag)).name)}</h1>",
        f"<p class='meta'>{' · '.join(meta)}</p>", _verdict(s),
        "<h2>Instrument errors</h2><p>σ: the fit's sigma, the larger of the Morelli-Klein "
        "coloured-residual bound and the Cramér-Rao one plus the process-noise share; "
        "σ Cramér-Rao: the white-residual bound; coloured/CR: the coloured-residual "
        "bound as computed over the Cramér-Rao one; σ IMU noise: the scatter the IMU's "
        "own noise (noise.ax ... noise.r) adds, which the output-error model takes as "
        "exact and σ does not contain; σ process noise: the share of model error "
        "(white noise on the state derivatives at the model-error level times "
        "process_noise.*), inside σ. The filter columns are the filter pass that started "
        "the fit.</p>", _model_error(s),
        _error_table(s),
        "<h2>Initial states</h2>", _state_table(s),
        "<h2>Residuals</h2>", _residual_table(s), imgs, "</body></html>",
    ])
