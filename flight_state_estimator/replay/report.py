"""The replay's HTML report: instrument-error table first, then plots (PNG, matplotlib Agg).

:func:`render_report` writes ``report.html`` and its PNGs into a directory
from a :class:`~flight_state_estimator.replay.pipeline.ReplayResult`. Values are shown in
engineering units (deg, deg/s, m/s^2, %, m, m/s); the data files stay SI.
The plots are :mod:`.plots`' panels on matplotlib Agg figures (no pyplot, no display).

:class:`ReportProcess`: the same rendering in a child process started before the
estimation, at a low priority, so that importing matplotlib (about 0.3 s) happens while
the estimation runs (the replay uses it for flights of more than
REPORT_PROCESS_MIN_TICKS output ticks, as for the output bag).

About 650 lines: one section of HTML per part of the result (verdict, accounting,
channels, the error table, the plots) and the child process that renders them, kept
together so that the report reads in one place.
"""

from __future__ import annotations

import contextlib
import html
import math
import os
import pickle
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from ..core.names import AUG_INDEX, ERROR_NAMES, OUTPUT_NAMES, STATE_NAMES
from .plots import DPI, Panel, Sheet

if TYPE_CHECKING:
    from .pipeline import ReplayResult

R2D = 180.0 / math.pi

ENG: dict[str, tuple[float, str]] = {
    "u": (1.0, "m/s"), "v": (1.0, "m/s"), "w": (1.0, "m/s"),
    "theta": (R2D, "deg"), "phi": (R2D, "deg"), "h": (1.0, "m"),
    "V": (1.0, "m/s"), "alpha": (R2D, "deg"), "beta": (R2D, "deg"),
    **{f"bias_{k}": (1.0, "m/s²") for k in ("ax", "ay", "az")},
    **{f"bias_{k}": (R2D, "deg/s") for k in ("p", "q", "r")},
    **{f"scale_{k}": (100.0, "%") for k in ("ax", "ay", "az", "p", "q", "r")},
    "bias_h": (1.0, "m"), "bias_V": (1.0, "m/s"),
    **{f"bias_{k}": (R2D, "deg") for k in ("alpha", "beta", "theta", "phi")},
    "scale_alpha": (100.0, "%"), "scale_beta": (100.0, "%"), "static_alpha": (1.0, "1/rad"),
}  # fmt: skip
"""name -> (factor from SI, engineering unit)."""

DESCRIPTION: dict[str, str] = {
    "bias_ax": "accelerometer bias, x (forward)",
    "bias_ay": "accelerometer bias, y (right)",
    "bias_az": "accelerometer bias, z (down)",
    "bias_p": "gyro bias, roll rate p",
    "bias_q": "gyro bias, pitch rate q",
    "bias_r": "gyro bias, yaw rate r",
    "scale_ax": "accelerometer scale factor, x",
    "scale_ay": "accelerometer scale factor, y",
    "scale_az": "accelerometer scale factor, z",
    "scale_p": "gyro scale factor, p",
    "scale_q": "gyro scale factor, q",
    "scale_r": "gyro scale factor, r",
    "bias_h": "altimeter bias",
    "bias_V": "airspeed bias",
    "bias_alpha": "angle-of-attack vane bias",
    "bias_beta": "sideslip vane bias",
    "bias_theta": "pitch attitude bias",
    "bias_phi": "roll attitude bias",
    "scale_alpha": "angle-of-attack vane scale factor (upwash)",
    "scale_beta": "sideslip vane scale factor (sidewash)",
    "static_alpha": "static source error with alpha (pressure altitude)",
    "u": "body velocity, forward",
    "v": "body velocity, right",
    "w": "body velocity, down",
    "theta": "pitch attitude",
    "phi": "roll attitude",
    "h": "pressure altitude",
}

LABEL: dict[str, str] = {
    "u": "u", "v": "v", "w": "w", "theta": "θ", "phi": "φ", "h": "h",
    "V": "V", "alpha": "α", "beta": "β",
    **{f"bias_{k}": f"bias {k}" for k in ("ax", "ay", "az", "p", "q", "r", "h", "V")},
    **{f"scale_{k}": f"scale {k}" for k in ("ax", "ay", "az", "p", "q", "r")},
    "bias_alpha": "bias α", "bias_beta": "bias β", "bias_theta": "bias θ", "bias_phi": "bias φ",
    "scale_alpha": "scale α", "scale_beta": "scale β", "static_alpha": "static α",
}  # fmt: skip

FLAG_SIGMA = 3.0


def eng(name: str, value: float) -> float:
    """SI value of ``name`` in its engineering unit."""
    return value * ENG[name][0]


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "–"
    if x == 0.0:
        return "0"
    return f"{x:.{digits}g}"


def _figure(rows: int, cols: int, width: float = 14.0, row_h: float = 2.6) -> tuple[Any, Any]:
    """A figure of matplotlib Axes with the report's margins (for plots that need Axes; the
    report's own plots are :mod:`.plots`' cheaper panels)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    height = row_h * rows + 1.2
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    # fixed margins (constrained layout costs more than the drawing itself)
    fig.subplots_adjust(left=0.06, right=0.985, bottom=0.55 / height, top=1.0 - 0.95 / height,
                        wspace=0.25, hspace=0.42 * 2.6 / row_h)
    return fig, axes


def _save(fig: Any, path: Path) -> None:
    fig.savefig(path, dpi=DPI)


def _read_truth_series(result: ReplayResult, max_rows: int = 6000) -> dict[str, np.ndarray] | None:
    """truth.csv beside truth.json, decimated to about max_rows rows, t as absolute stamp."""
    truth = result.truth
    if not truth or "_path" not in truth:
        return None
    path = Path(truth["_path"]).with_name("truth.csv")
    if not path.is_file():
        return None
    try:
        cols = list(truth.get("truth_csv", {}).get("columns", []))
        rate = float(truth.get("truth_csv", {}).get("rate_hz", 0.0))
        dur = float(truth.get("duration", 0.0))
        stride = max(1, int(rate * dur / max_rows)) if rate > 0 and dur > 0 else 1
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
            lines = [ln for i, ln in enumerate(fh) if i % stride == 0]
        data = np.loadtxt(lines, delimiter=",", ndmin=2) if lines else np.zeros((0, len(header)))
        cols = header or cols
        out = {c: data[:, i] for i, c in enumerate(cols)}
        out["t"] = out["t"] + float(truth.get("t0", 0.0))
        return out
    except (OSError, ValueError, KeyError, IndexError):
        return None


def _span(*arrays: Any) -> tuple[float, float] | None:
    vals = [np.asarray(a, float).ravel() for a in arrays if a is not None]
    vals = [v[np.isfinite(v)] for v in vals]
    vals = [v for v in vals if v.size]
    if not vals:
        return None
    return float(min(v.min() for v in vals)), float(max(v.max() for v in vals))


def _set_ylim(panel: Panel, lines: Sequence[Any], band: Sequence[Any] = (),
              clamp: float = 2.0) -> None:
    """y-limits from the lines (estimate, measurements, truth) and the band.

    The band widens the limits by at most ``clamp`` times the lines' span, so a
    large early (or unobservable) sigma does not flatten the curves.
    """
    d = _span(*lines)
    if d is None:
        return
    lo, hi = d
    span = hi - lo
    if span <= 0.0:
        span = max(abs(hi), 1.0) * 1e-3
    b = _span(*band)
    if b is not None:
        lo = max(min(lo, b[0]), d[0] - clamp * span)
        hi = min(max(hi, b[1]), d[1] + clamp * span)
    if hi <= lo:
        lo, hi = lo - 0.5 * span, hi + 0.5 * span
    pad = 0.06 * (hi - lo)
    panel.set_ylim(lo - pad, hi + pad)


def _outputs_of(z: np.ndarray) -> np.ndarray:
    """Model outputs (h, V, alpha, beta, theta, phi) of rows of states (n, 6)."""
    u, v, w = z[:, 0], z[:, 1], z[:, 2]
    V = np.maximum(np.sqrt(u * u + v * v + w * w), 1e-9)
    return np.column_stack([z[:, 5], V, np.arctan2(w, u), np.arcsin(np.clip(v / V, -1, 1)),
                            z[:, 3], z[:, 4]])


SHEETS = ("states", "errors", "innovations", "nis")
"""The report's PNGs (``<name>.png``), in the order report.html shows them."""


def render_report(out_dir: str | Path, result: ReplayResult,
                  sheets: Sequence[str] | None = None) -> list[str]:
    """Write report.html and its PNGs into out_dir; return the file names written.

    ``sheets``: only these of SHEETS, and no report.html (:func:`write_html` writes it
    once every sheet is there: the report processes draw the sheets in parallel)."""
    only = None if sheets is None else set(sheets)
    out = Path(out_dir)
    s = result.summary
    est = result.estimates
    t_ref = float(s["t_start"])
    t = est[:, 0] - t_ref
    n = len(AUG_INDEX)
    z = est[:, 1 : 1 + n]
    sig = est[:, 1 + n :]
    truth_err = (result.truth or {}).get("errors", {})
    series = _read_truth_series(result) if only is None or "states" in only else None
    files: list[str] = []
    t_end = float(s.get("t_end", t_ref + (t[-1] if len(t) else 1.0))) - t_ref

    if only is None or "states" in only:
        # --- states vs measurements
        sheet = Sheet(3, 3, "Flight states: estimate vs measurements (FRD body axes)", row_h=2.8)
        sheet.set_xlim(0.0, t_end)
        outs = _outputs_of(z[:, :6]) if len(z) else np.zeros((0, 6))
        panels = [
            ("u", z[:, 0], sig[:, 0], None), ("v", z[:, 1], sig[:, 1], None),
            ("w", z[:, 2], sig[:, 2], None),
            ("V", outs[:, 1], None, "V"), ("alpha", outs[:, 2], None, "alpha"),
            ("beta", outs[:, 3], None, "beta"),
            ("theta", z[:, 3], sig[:, 3], "theta"), ("phi", z[:, 4], sig[:, 4], "phi"),
            ("h", z[:, 5], sig[:, 5], "h"),
        ]  # fmt: skip
        for i, (ax, (name, val, sd, meas)) in enumerate(zip(sheet.flat, panels, strict=True)):
            k, unit = ENG[name]
            lines: list[Any] = [val * k]
            band: list[Any] = []
            if meas is not None:
                m = result.innovations.get(meas)
                if m is not None and len(m):
                    ax.points(m[:, 0] - t_ref, m[:, 1] * k, color="0.6",
                              label="measured (with its bias)")
                    lines.append(m[:, 1] * k)
            if sd is not None:
                band = [(val - 3 * sd) * k, (val + 3 * sd) * k]
                ax.band(t, band[0], band[1], color="C0", alpha=0.2, label="±3σ")
            ax.line(t, val * k, color="C0", lw=1.2, label="estimate")
            if series is not None and name in series:
                ax.line(series["t"] - t_ref, series[name] * k, color="k", ls="--", lw=0.9,
                        label="truth")
                lines.append(series[name] * k)
            _set_ylim(ax, lines, band)
            ax.set_labels(DESCRIPTION.get(name, {"V": "true airspeed", "alpha": "angle of attack",
                                                 "beta": "sideslip"}.get(name, name)),
                          f"{LABEL[name]} ({unit})", "time (s)", legend=i in (0, 3))
        sheet.save(out / "states.png")
        files.append("states.png")

    if only is None or "errors" in only:
        # --- instrument errors converging, +-3 sigma
        sheet = Sheet(7, 3, "Instrument errors: estimate with ±3σ band (FRD body axes)", row_h=2.3)
        sheet.set_xlim(0.0, t_end)
        for j, (ax, name) in enumerate(zip(sheet.flat, ERROR_NAMES, strict=True)):
            i = AUG_INDEX[name]
            k, unit = ENG[name]
            ax.band(t, (z[:, i] - 3 * sig[:, i]) * k, (z[:, i] + 3 * sig[:, i]) * k,
                    color="C0", alpha=0.2, label="±3σ")
            ax.line(t, z[:, i] * k, color="C0", lw=1.2, label="estimate")
            lines = [z[:, i] * k]
            if name in truth_err:
                ax.hline(truth_err[name] * k, color="k", ls="--", lw=1.0, label="truth")
                lines.append(np.array([truth_err[name] * k]))
            late = t >= (t[-1] * 0.5 if len(t) else 0.0)  # the band as it converges
            band = [(z[late, i] - 3 * sig[late, i]) * k, (z[late, i] + 3 * sig[late, i]) * k]
            _set_ylim(ax, lines, band, clamp=np.inf)
            ax.set_labels(DESCRIPTION[name], f"{LABEL[name]} ({unit})", "time (s)", legend=j == 0)
        sheet.save(out / "errors.png")
        files.append("errors.png")

    if only is None or "innovations" in only:
        # --- innovations
        sheet = Sheet(2, 3, "Innovations (measured - predicted) with their predicted ±3σ",
                      row_h=3.0)
        sheet.set_xlim(0.0, t_end)
        for j, (ax, name) in enumerate(zip(sheet.flat, OUTPUT_NAMES, strict=True)):
            k, unit = ENG[name]
            m = result.innovations.get(name)
            if m is not None and len(m):
                tt = m[:, 0] - t_ref
                acc = m[:, 4] > 0.5
                ax.points(tt[acc], m[acc, 2] * k, color="C0", label="innovation")
                if (~acc).any():
                    ax.points(tt[~acc], m[~acc, 2] * k, color="C3", size=4, marker="x",
                              label="rejected (gate)")
                order = np.argsort(tt)
                ax.line(tt[order], 3 * m[order, 3] * k, color="C1", lw=1.0, label="±3σ (predicted)")
                ax.line(tt[order], -3 * m[order, 3] * k, color="C1", lw=1.0)
                lim = np.nanpercentile(np.abs(m[:, 2] * k), 99.5) if len(m) > 10 else None
                if lim is not None and math.isfinite(lim):
                    top = max(lim, float(np.nanmedian(3 * m[:, 3] * k))) * 1.6
                    if top > 0.0:
                        ax.set_ylim(-top, top)
            ax.set_labels(f"{name} measurement innovation", f"{LABEL[name]} innovation ({unit})",
                          "time (s)", legend=j == 0)
        sheet.save(out / "innovations.png")
        files.append("innovations.png")

    if only is None or "nis" in only:
        # --- NIS
        from ..core.stats import chi2_bounds

        window = int(result.params.get("nis_window", 200))
        sheet = Sheet(1, 3, "Normalized innovation squared with chi-square bounds "
                      "(history decimated)", row_h=3.4)
        sheet.set_xlim(0.0, t_end)
        for ax, kind in zip(sheet.flat, ("air_data", "altitude", "attitude"), strict=True):
            ax.log = True
            m = result.nis.get(kind)
            title = f"{kind}: no updates"
            if m is not None and len(m):
                tt = m[:, 0] - t_ref
                dof = max(1, round(float(np.median(m[:, 2]))))
                ax.points(tt, np.maximum(m[:, 1], 1e-6), color="C0", label="NIS")
                lo, hi = chi2_bounds(dof)
                ax.hline(lo, color="C1", lw=1.0, label=f"χ²({dof}) 95% bounds")
                ax.hline(hi, color="C1", lw=1.0)
                w = min(window, len(m))
                if w >= 2:
                    avg = np.convolve(m[:, 1], np.ones(w) / w, mode="valid")
                    ax.line(tt[w - 1 :], avg, color="C2", lw=1.5, label=f"mean of {w}")
                    alo, ahi = chi2_bounds(dof * w)
                    ax.hline(alo / w, color="C2", ls=":", lw=1.0, label="95% bounds of the mean")
                    ax.hline(ahi / w, color="C2", ls=":", lw=1.0)
                title = f"{kind}: NIS (dof {dof}, expected mean {dof})"
            ax.set_labels(title, "NIS", "time (s)", legend=True)
        sheet.save(out / "nis.png")
        files.append("nis.png")

    if only is not None:
        return files
    return [*write_html(out, result, files), *files]


def write_html(out_dir: str | Path, result: ReplayResult, files: Sequence[str]) -> list[str]:
    """report.html showing ``files`` (the sheets' PNGs) into out_dir; ["report.html"]."""
    (Path(out_dir) / "report.html").write_text(_html(result, files), encoding="utf-8")
    return ["report.html"]


# ---------------------------------------------------------------------------
# In a child process
# ---------------------------------------------------------------------------

REPORT_PROCESS_MIN_TICKS = 2000
"""Render the report in child processes (:class:`ReportProcess`) for flights with more
output ticks than this (a short one does not repay the processes)."""

PROCESS_SHEETS = (("errors", "nis"), ("states", "innovations"))
"""The sheets of each report process when the host has a CPU to spare
(:func:`process_sheets`): two processes draw them in parallel (about equal halves of the
drawing time; report.html is written by the replay once they are done)."""


def process_sheets(load: float | None = None,
                   cpus: int | None = None) -> tuple[tuple[str, ...], ...]:
    """The sheets of each report process: PROCESS_SHEETS (two processes) when the 1-minute
    load average ``load`` (default: the host's) leaves a CPU to spare beside the replay
    (below ``cpus`` - 0.5); else all of them in one process. On a saturated host a second
    process only adds its imports to the CPUs' queue (the 180 s flight's report took a
    median 3.2 s with two and 2.5 s with one at load 10-13 on 2 CPUs). The files are the
    same either way."""
    if load is None:
        load = os.getloadavg()[0]
    if cpus is None:
        cpus = os.cpu_count() or 1
    return PROCESS_SHEETS if load < cpus - 0.5 else (SHEETS,)


class RenderError(Exception):
    """The child process's render_report raised; the text is ``"Type: message"``."""


class ReportProcessError(Exception):
    """The child process did not answer (it could not start, import or send): the caller
    renders in its own process instead."""


class ReportProcess:
    """A child process (``python -c``, low priority) that imports matplotlib and this module
    while the replay estimates, then renders ``sheets`` of one report (:meth:`send`, then
    :meth:`receive`; :meth:`render`: both)."""

    def __init__(self, sheets: Sequence[str] | None = None) -> None:
        """``sheets``: those of SHEETS, without report.html; None: the whole report."""
        self.sheets = None if sheets is None else tuple(sheets)
        root = str(Path(__file__).resolve().parents[2])  # holds flight_state_estimator/
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
        env.setdefault("MPLBACKEND", "Agg")
        self._stderr = tempfile.TemporaryFile()
        code = "from flight_state_estimator.replay.report import report_child; report_child()"
        try:
            self.proc: subprocess.Popen[bytes] | None = subprocess.Popen(
                [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                stderr=self._stderr, env=env, cwd=root)
        except OSError as err:
            raise ReportProcessError(str(err)) from None

    def render(self, out_dir: str | Path, result: ReplayResult) -> list[str]:
        """render_report(out_dir, result, sheets) in the child: the PNGs' names;
        RenderError if it raised there, ReportProcessError if the child failed otherwise."""
        self.send(out_dir, result)
        return self.receive()

    def send(self, out_dir: str | Path, result: ReplayResult) -> None:
        """Give the child the report to draw (it starts at once); ReportProcessError if
        the child is gone."""
        proc = self.proc
        if proc is None:
            raise ReportProcessError("no report process")
        payload = {"out": str(Path(out_dir).resolve()), "sheets": self.sheets,
                   "summary": result.summary, "estimates": result.estimates,
                   "innovations": result.innovations, "nis": result.nis,
                   "truth": result.truth, "bag": str(result.bag),
                   "params": dict(result.params)}
        # the replay waits for the report now: the child back to this process's priority
        # at once (it may still be importing, at its low priority, on a busy host)
        with contextlib.suppress(OSError):  # (allowed only with CAP_SYS_NICE)
            os.setpriority(os.PRIO_PROCESS, proc.pid, os.getpriority(os.PRIO_PROCESS, 0))
        try:
            assert proc.stdin is not None
            pickle.dump(payload, proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.close()
        except Exception as err:
            self._failed(err)

    def receive(self) -> list[str]:
        """The child's answer to :meth:`send` (the files it wrote)."""
        proc = self.proc
        if proc is None:
            raise ReportProcessError("no report process")
        try:
            assert proc.stdout is not None
            status, value = pickle.load(proc.stdout)
        except Exception as err:
            self._failed(err)
        proc.wait()
        self.proc = None
        if status != "ok":
            raise RenderError(value)
        return list(value)

    def _failed(self, err: Exception) -> NoReturn:
        self.close()
        self._stderr.seek(0)
        tail = self._stderr.read()[-300:].decode("utf-8", "replace").strip()
        raise ReportProcessError(f"{type(err).__name__}: {err} {tail}") from None

    def close(self) -> None:
        """End the child if it is still there (an error before render)."""
        proc, self.proc = self.proc, None
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def report_child() -> None:
    """Entry of the report process: import (at a low priority), then render the one report
    (or its sheets) pickled on stdin; answers ``("ok", files)`` or
    ``("error", "Type: message")``."""
    niceness = None
    with contextlib.suppress(OSError, AttributeError):
        niceness = os.nice(0)
        os.nice(10)  # the imports take what the estimation leaves
    inp, outp = sys.stdin.buffer, sys.stdout.buffer
    try:
        import importlib

        for name in ("matplotlib.figure", "matplotlib.lines", "matplotlib.patches",
                     "matplotlib.text", "matplotlib.backends.backend_agg"):
            importlib.import_module(name)  # the imports, while the replay estimates

        from ..core.stats import chi2_bounds

        chi2_bounds(3)
        payload = pickle.load(inp)
    except BaseException as err:
        pickle.dump(("error", f"{type(err).__name__}: {err}"), outp)
        outp.flush()
        return
    out = payload.pop("out")
    sheets = payload.pop("sheets", None)
    if niceness is not None:  # the replay waits for the report now: back to its priority
        with contextlib.suppress(OSError):  # (allowed only with CAP_SYS_NICE)
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
    try:
        files = render_report(out, SimpleNamespace(**payload), sheets)
        answer: tuple[str, Any] = ("ok", files)
    except Exception as err:
        answer = ("error", f"{type(err).__name__}: {err}")
    pickle.dump(answer, outp)
    outp.flush()


# ---------------------------------------------------------------------------
# HTML
# ---------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:1.5em;color:#222;
max-width:1300px}
h1{font-size:1.5em;margin-bottom:.2em}
h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5em 0;font-size:.92em}
th,td{padding:.25em .7em;border-bottom:1px solid #e4e4e4;text-align:right}
th{background:#f4f4f4} td.l,th.l{text-align:left}
tr.bad td{background:#fde2e2} tr.held td{color:#888}
.ok{color:#17702b;font-weight:600} .bad{color:#b00020;font-weight:600}
.meta{color:#555} img{max-width:100%;border:1px solid #ddd;margin:.4em 0}
.verdict{font-size:1.15em;padding:.5em .8em;border-radius:4px;margin:.3em 0 .8em}
.v-ok{background:#e3f4e6;color:#17702b} .v-suspect{background:#fff1d6;color:#8a5a00}
.v-failed{background:#fde2e2;color:#b00020}
code{background:#f4f4f4;padding:0 .2em}
"""


def _row(cells: Sequence[str], cls: str = "", left: int = 1) -> str:
    tds = "".join(
        f'<td class="l">{c}</td>' if i < left else f"<td>{c}</td>" for i, c in enumerate(cells)
    )
    return f'<tr class="{cls}">{tds}</tr>' if cls else f"<tr>{tds}</tr>"


def _head(cells: Sequence[str], left: int = 1) -> str:
    ths = "".join(
        f'<th class="l">{c}</th>' if i < left else f"<th>{c}</th>" for i, c in enumerate(cells)
    )
    return f"<tr>{ths}</tr>"


OBSERVED_RATIO = 0.8
"""An error whose sigma is still above this fraction of its prior sigma is 'not observed'."""


def _error_table(s: Mapping[str, Any], params: Mapping[str, Any]) -> tuple[str, str]:
    final, sigma = s["final"], s["sigma"]
    truth = s.get("truth")
    es = s.get("error_sigma", {})
    head = ["error", "description", "unit", "estimate", "σ", "σ / prior σ"]
    if truth:
        head += ["truth", "error", "error / σ", ""]
    rows = [_head(head, left=2)]
    n_ok = n_bad = 0
    unobserved = []
    for name in ERROR_NAMES:
        k, unit = ENG[name]
        held = not bool(params.get(f"estimate.{name}", True))
        prior = float(params.get(f"prior_sigma.{name}", math.nan))
        ratio = sigma[name] / prior if prior > 0 else math.nan
        note = ""
        if held:
            note = " (held)"
        elif ratio > OBSERVED_RATIO:
            note = " (not observed: σ ≈ prior)"
            unobserved.append(name)
        desc = html.escape(DESCRIPTION[name] + note)
        cells = [f"<code>{name}</code>", desc, unit, _fmt(final[name] * k),
                 _fmt(sigma[name] * k, 3), f"{100 * ratio:.0f}%" if math.isfinite(ratio) else "–"]
        cls = "held" if held else ""
        if truth:
            if name in truth:
                e = es.get(name)
                err = (final[name] - truth[name]) * k
                bad = e is None or abs(e) > FLAG_SIGMA
                if not held:
                    n_bad += bad
                    n_ok += not bad
                mark = '<span class="bad">&gt; 3σ</span>' if bad else '<span class="ok">ok</span>'
                cells += [_fmt(truth[name] * k), _fmt(err, 3), _fmt(e, 2), mark]
                if bad and not held:
                    cls = "bad"
            else:
                cells += ["–", "–", "–", ""]
        rows.append(_row(cells, cls, left=2))
    verdict = ""
    if truth:
        cls = "ok" if n_bad == 0 else "bad"
        verdict = (f'<p class="{cls}">{n_ok} of {n_ok + n_bad} estimated instrument errors within '
                   f"{FLAG_SIGMA:g}σ of the truth.</p>")
    if unobserved:
        names = ", ".join(f"<code>{n}</code>" for n in unobserved)
        verdict += (f"<p class='meta'>Not observed by this flight (σ still above "
                    f"{100 * OBSERVED_RATIO:.0f}% of its prior): {names}. Their estimates are "
                    "essentially the prior; more or other maneuvers, or another reference, are "
                    "needed.</p>")
    return "<table>" + "".join(rows) + "</table>", verdict


def _states_table(s: Mapping[str, Any]) -> str:
    rows = [_head(["state", "description", "unit", "final estimate", "σ"], left=2)]
    for name in STATE_NAMES:
        k, unit = ENG[name]
        rows.append(_row([f"<code>{name}</code>", DESCRIPTION[name], unit,
                          _fmt(s["final"][name] * k, 6), _fmt(s["sigma"][name] * k, 3)], left=2))
    return "<table>" + "".join(rows) + "</table>"


def _inputs_table(s: Mapping[str, Any]) -> str:
    rows = [_head(["input", "bag topic", "messages", "rejected", "reasons"], left=2)]
    for topic, count in s["messages"].items():
        det = s.get("rejected_detail", {}).get(topic, {})
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(det.items())) or "–"
        rows.append(_row([f"<code>{topic}</code>", f"<code>{s['topics'].get(topic) or '–'}</code>",
                          str(count), str(s["rejected"].get(topic, 0)), html.escape(reasons)],
                         left=2))
    return "<table>" + "".join(rows) + "</table>"


def _nis_table(s: Mapping[str, Any]) -> str:
    rows = [_head(["measurement", "updates", "mean NIS", "mean dof", "NIS / dof (expect 1)",
                   "outside 95% bounds (expect 5%)"])]
    for kind, st in s["nis"].items():
        if not st.get("updates"):
            rows.append(_row([kind, "0", "–", "–", "–", "–"]))
            continue
        rows.append(_row([kind, str(st["updates"]), _fmt(st["mean"], 3), _fmt(st["dof"], 3),
                          _fmt(st["mean_normalized"], 3), f"{100 * st['outside_95']:.1f}%"]))
    return "<table>" + "".join(rows) + "</table>"


def _verdict_line(s: dict[str, Any]) -> str:
    """The report's first line: the estimator's verdict on its answer, in colour, with the
    reasons that set it (and the notes below it)."""
    v = s.get("verdict")
    if v is None:
        return ""
    status = v["status"]
    worst = [r for r, lv in zip(v["reasons"], v["levels"], strict=True) if lv == status]
    notes = [r for r, lv in zip(v["reasons"], v["levels"], strict=True) if lv == "note"]
    text = {"ok": "Verdict: ok, the estimate can be trusted within its sigmas",
            "suspect": "Verdict: suspect, the sigmas may not cover the error",
            "failed": "Verdict: failed, do not use these numbers"}[status]
    body = ("<ul>" + "".join(f"<li>{html.escape(r)}</li>" for r in worst) + "</ul>"
            if status != "ok" else "")
    more = ("<details><summary>notes</summary><ul>"
            + "".join(f"<li>{html.escape(r)}</li>" for r in notes) + "</ul></details>"
            if notes else "")
    return f"<div class='verdict v-{status}'><b>{text}</b>{body}{more}</div>"


def _html(result: ReplayResult, files: Sequence[str]) -> str:
    s = result.summary
    params = result.params
    table, verdict = _error_table(s, params)
    n_msgs = sum(s["messages"].values())
    n_rej = sum(s["rejected"].values())
    gaps = s["imu_gaps"]
    seqn = s["sequencing"]
    rt = s.get("realtime_factor")
    meta = [
        f"bag <code>{html.escape(str(result.bag))}</code>",
        f"filter <b>{html.escape(s['filter'])}</b>"
        + (" relinearized (3 passes)" if s.get("passes", 1) > 1 else "")
        + (", smoothed (fixed-interval RTS: every row from the whole record)"
           if s.get("method") == "smoother" else ""),
        f"{s['duration_s']:.1f} s of flight, {s['estimates']} estimates",
        f"{n_msgs} messages, {n_rej} rejected",
        f"replay {s['runtime_s']:.2f} s" + (f" ({rt:.0f}x real time)" if rt else ""),
    ]
    if gaps["count"]:
        meta.append(f'<span class="bad">{gaps["count"]} IMU gaps (longest '
                    f'{gaps["longest_s"]:.3f} s)</span>')
    if seqn["time_jumps"]:
        meta.append(f'<span class="bad">{seqn["time_jumps"]} time jumps</span>')
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>Replay report: {html.escape(Path(str(result.bag)).name)}</title>",
        f"<style>{_CSS}</style></head><body>",
        _verdict_line(s),
        f"<h1>Instrument errors: {html.escape(Path(str(result.bag)).name)}</h1>",
        f"<p class='meta'>{' · '.join(meta)}</p>",
        verdict,
        table,
        "<p class='meta'>Final estimates at the last IMU sample. Errors in the contract's model "
        "(FRD body axes): measured = (1 + scale) true + bias for IMU inputs, measured = true + "
        "bias for outputs. σ is the filter's one-sigma uncertainty.</p>",
        '<h2>Instrument errors over time</h2><img src="errors.png" alt="instrument errors">',
        '<h2>States and measurements</h2><img src="states.png" alt="states">',
        _states_table(s),
        '<h2>Innovations</h2><img src="innovations.png" alt="innovations">',
        '<h2>Consistency (NIS)</h2>',
        _nis_table(s),
        '<img src="nis.png" alt="NIS">',
        "<h2>Inputs</h2>",
        _inputs_table(s),
    ]
    if gaps["count"]:
        items = "".join(f"<li>at {g['t'] - s['t_start']:.3f} s: {g['length_s']:.3f} s</li>"
                        for g in gaps["gaps"])
        parts.append(f"<p>IMU gaps longer than {gaps['threshold_s']:g} s (the estimate coasted "
                     f"on the last sample):</p><ul>{items}</ul>")
    if seqn["events"]:
        items = "".join(f"<li>{html.escape(str(ev['message']))}</li>" for ev in seqn["events"])
        parts.append(f"<p>Sequencing events:</p><ul>{items}</ul>")
    nondefault = s.get("params", {})
    if nondefault:
        items = "".join(f"<li><code>{html.escape(k)} = {html.escape(repr(v))}</code></li>"
                        for k, v in nondefault.items())
        parts.append(f"<h2>Parameters (non-default)</h2><ul>{items}</ul>")
    tm = s.get("timing", {})
    parts.append(
        "<p class='meta'>Timing: "
        + ", ".join(f"{k} {v:.2f} s" for k, v in tm.items() if isinstance(v, float))
        + ". Files: estimates.csv, summary.json"
        + (", estimates/ (output bag)" if "bag" in s.get("outputs", {}) else "")
        + ".</p>"
    )
    parts.append("</body></html>\n")
    return "\n".join(p for p in parts if p)
