"""The report's cheap plots (replay/plots.py) and its child process (report.ReportProcess).

- ticks, tick labels and thinning;
- a Sheet draws panels of the given geometry into a PNG;
- the report rendered in the child process is the one rendered here, byte for byte; a
  failure inside it is the report's error, a child that cannot work leaves the rendering
  to the replay's own process.
"""

from __future__ import annotations

import types

import numpy as np
import pytest

from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.replay import plots, report


def test_nice_ticks_and_labels():
    assert plots.nice_ticks(0.0, 180.0, 6) == [0.0, 50.0, 100.0, 150.0]
    assert plots.nice_ticks(-0.013, 0.021, 4) == pytest.approx([-0.01, 0.0, 0.01, 0.02])
    assert plots.tick_labels([-0.01, 0.0, 0.01, 0.02]) == ["\u22120.01", "0.00", "0.01", "0.02"]
    assert plots.tick_labels([0.0, 2.5, 5.0]) == ["0.0", "2.5", "5.0"]
    assert plots.tick_labels([960.0, 1040.0, 1120.0]) == ["960", "1040", "1120"]
    assert plots.tick_labels([1e-5, 2e-5]) == ["1e-05", "2e-05"]
    assert plots.nice_ticks(1.0, 1.0) == [1.0]


def test_thin_keeps_the_ends():
    x = np.arange(10_000.0)
    (t,) = plots.thin(x, max_points=1000)
    assert t[0] == 0.0 and t[-1] == 9999.0 and len(t) <= 1001
    assert np.all(np.diff(t) > 0)
    short = np.arange(10.0)
    assert plots.thin(short)[0] is short


def test_sheet_draws_a_png(tmp_path):
    from PIL import Image

    sheet = plots.Sheet(2, 3, "title", row_h=3.0)
    sheet.set_xlim(0.0, 10.0)
    x = np.linspace(0.0, 10.0, 5000)
    for i, p in enumerate(sheet.flat):
        p.log = i == 5
        p.band(x, np.sin(x) - 0.2 + 2, np.sin(x) + 0.2 + 2, label="band")
        p.line(x, np.sin(x) + 2, label="line")
        p.points(x, np.cos(x) + 2, color="0.6", label="points")
        p.hline(2.0, ls="--", label="level")
        p.set_labels(f"panel {i}", "y (m)", "time (s)", legend=i == 0)
    sheet.save(tmp_path / "s.png")
    im = Image.open(tmp_path / "s.png")
    assert im.size == (14 * plots.DPI, round((3.0 * 2 + 1.2) * plots.DPI))
    a = np.asarray(im.convert("L"))
    assert (a < 128).mean() > 0.005  # something is drawn


def _result(bag, tmp_path):
    captured = {}
    orig = report.render_report

    def keep(out, result, sheets=None):
        captured["r"] = result
        return orig(out, result, sheets)

    mp = pytest.MonkeyPatch()
    mp.setattr(report, "render_report", keep)
    try:
        replay.replay_bag(bag, tmp_path / "ref", write_bag=False)
    finally:
        mp.undo()
    return captured["r"]


def test_child_process_renders_the_same_report(sim_bag, tmp_path):
    res = _result(sim_bag, tmp_path)
    (tmp_path / "here").mkdir()
    (tmp_path / "child").mkdir()
    files = report.render_report(tmp_path / "here", res)
    proc = report.ReportProcess()
    try:
        got = proc.render(tmp_path / "child", res)
    finally:
        proc.close()
    assert got == files
    for f in files:
        assert (tmp_path / "child" / f).read_bytes() == (tmp_path / "here" / f).read_bytes(), f


def test_two_children_draw_the_same_report(sim_bag, tmp_path):
    """The report processes' halves (PROCESS_SHEETS) and report.html written after them
    are the files of the report drawn in one process, byte for byte."""
    res = _result(sim_bag, tmp_path)
    (tmp_path / "here").mkdir()
    (tmp_path / "two").mkdir()
    files = report.render_report(tmp_path / "here", res)
    procs = [report.ReportProcess(sheets) for sheets in report.PROCESS_SHEETS]
    try:
        got = replay._filter_report(tmp_path / "two", res, procs)
    finally:
        for p in procs:
            p.close()
    assert got == files == ["report.html", *(f"{n}.png" for n in report.SHEETS)]
    assert sorted(n for s in report.PROCESS_SHEETS for n in s) == sorted(report.SHEETS)
    for f in files:
        assert (tmp_path / "two" / f).read_bytes() == (tmp_path / "here" / f).read_bytes(), f


def test_two_processes_only_with_a_cpu_to_spare():
    assert report.process_sheets(0.3, 2) == report.PROCESS_SHEETS
    assert report.process_sheets(1.6, 2) == (report.SHEETS,)
    assert report.process_sheets(1.6, 4) == report.PROCESS_SHEETS


def test_one_child_draws_the_same_report(sim_bag, tmp_path):
    res = _result(sim_bag, tmp_path)
    (tmp_path / "here").mkdir()
    (tmp_path / "one").mkdir()
    files = report.render_report(tmp_path / "here", res)
    proc = report.ReportProcess(report.SHEETS)
    try:
        got = replay._filter_report(tmp_path / "one", res, [proc])
    finally:
        proc.close()
    assert got == files
    for f in files:
        assert (tmp_path / "one" / f).read_bytes() == (tmp_path / "here" / f).read_bytes(), f


@pytest.mark.parametrize("load", [0.0, 50.0])
def test_replay_uses_the_children_for_long_flights(sim_bag, tmp_path, monkeypatch, load):
    made = []
    orig = report.ReportProcess.__init__

    def spy(self, sheets=None):
        made.append(self)
        orig(self, sheets)

    monkeypatch.setattr(report.ReportProcess, "__init__", spy)
    monkeypatch.setattr(report, "REPORT_PROCESS_MIN_TICKS", 100)
    monkeypatch.setattr(report.os, "getloadavg", lambda: (load, load, load))
    s = replay.replay_bag(sim_bag, tmp_path / "o", write_bag=False)
    assert len(made) == (len(report.PROCESS_SHEETS) if load < 1.0 else 1)
    assert all(p.proc is None for p in made)  # used, and ended
    assert s["report_files"][0] == "report.html" and "report_error" not in s
    assert all((tmp_path / "o" / f).is_file() for f in s["report_files"])


@pytest.mark.parametrize("step", ["send", "receive"])
def test_a_failing_child_leaves_its_sheets_to_this_process(sim_bag, tmp_path, monkeypatch,
                                                           step):
    orig = getattr(report.ReportProcess, step)
    here = []

    def broken(self, *args):
        if self.sheets == report.PROCESS_SHEETS[0]:
            raise report.ReportProcessError("gone")
        return orig(self, *args)

    def spy(out, result, sheets=None):
        here.append(sheets)
        return render(out, result, sheets)

    render = report.render_report
    monkeypatch.setattr(report, "REPORT_PROCESS_MIN_TICKS", 100)
    monkeypatch.setattr(report.os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    monkeypatch.setattr(report.ReportProcess, step, broken)
    monkeypatch.setattr(report, "render_report", spy)
    s = replay.replay_bag(sim_bag, tmp_path / "o", write_bag=False)
    assert here == [list(report.PROCESS_SHEETS[0])]  # only the failed child's sheets
    assert "report_error" not in s
    assert s["report_files"] == ["report.html", *(f"{n}.png" for n in report.SHEETS)]
    assert all((tmp_path / "o" / f).is_file() for f in s["report_files"])


def test_an_error_inside_the_child_is_the_reports_error(tmp_path):
    proc = report.ReportProcess()
    bad = types.SimpleNamespace(summary={}, estimates=np.zeros((0, 55)), innovations={},
                                nis={}, truth=None, bag="b", params={})
    try:
        with pytest.raises(report.RenderError, match="KeyError"):
            proc.render(tmp_path, bad)
    finally:
        proc.close()
