"""Offline replay: a bag in; estimates, a summary, a report and an output bag out.

``flight-state-estimator replay BAG --out DIR`` (:mod:`.cli`) and :func:`replay_bag` for
tests and tools. The bag's input messages are read in bag (arrival) order,
converted at the edge (:mod:`~flight_state_estimator.ros.convert`) and pushed through the
same :class:`~flight_state_estimator.core.sequencer.Sequencer` the live node uses
(:mod:`.feed`), so the same messages give the same estimates. Times are the messages'
header stamps. The filter's pass runs without the sequencer's checkpoints (they are read
only to re-sequence a late sample) and starts again with them at the first late sample to
re-sequence: the same outputs, and a bag with late samples reads its start twice.

Written into DIR (atomically, :mod:`.outdir`: everything is written into a temporary
folder beside DIR that is renamed at the end, so DIR holds all files or none):

- ``estimates.csv``: ``t`` (s, header stamps), every state and instrument
  error, ``sigma_<name>`` of each; one row per IMU sample (streamed in chunks, :mod:`.sinks`);
- ``summary.json``: filter, final estimate and sigma, message / rejected
  counts per input topic, NIS statistics, IMU gaps, sequencing events,
  run time; with a truth: ``truth`` and ``error_sigma`` (:mod:`.summary`);
- ``report.html`` and its PNG plots (:mod:`.report`);
- ``estimates/``: a rosbag2 folder (mcap: ``estimates/estimates.mcap``) with
  ``/state``, ``/imu/corrected`` and ``/instrument_errors`` at ``publish_rate``
  (stamp time; 0 = every IMU sample).

A :class:`ReplayJob` holds one replay (its bag, folder, parameters, topics, truth and
options) from the checks of its input to the committed folder. Bad input (not a bag,
unreadable bag, missing topic, wrong type, no estimate, existing DIR without --force,
bad parameters) raises :class:`~.errors.ReplayError` with a one-line message; the
command line prints it and returns 2 without a traceback. docs/replay.md describes all
of this in more detail.

About 500 lines: the job's stages (checks, feed, sinks, estimator, report process,
commit) share one ReplayJob and its error handling; the sinks, recorder, output folder,
summary and report are modules of their own.
"""

from __future__ import annotations

import contextlib
import gc
import shutil
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.estimator import Estimate, FlightEstimator
from ..core.oem_record import RecordingEstimator
from ..core.reference import ReferenceTrajectory
from ..core.relinearize import NoEstimateError, run_passes
from ..core.sequencer import HistoryNeeded, Sequencer
from ..core.smoother import SmoothingEstimator
from ..params.files import resolve
from ..params.schema import ParameterError
from ..ros import bagio
from ..ros.convert import DEFAULT_TOPICS
from ..text import one_line
from .errors import ReplayError
from .feed import feed
from .inputs import (
    REQUIRED_KINDS,
    bag_error_text,
    find_truth,
    load_truth,
    parse_remaps,
    plan_topics,
    wrong_type_connections,
    wrong_type_warning,
)
from .oem_run import FILTER_CSV_NAME, METHODS, FrameProbe, oem_result
from .outdir import (
    BAG_NAME,
    CSV_NAME,
    REPORT_NAME,
    SUMMARY_NAME,
    check_out_dir,
    commit,
    make_tmp,
    out_lock,
    write_json,
)
from .recorder import PassRecorder, Recorder
from .sinks import CSV_COLUMNS, BagSink, CsvSink, Reservoir, bag_in_child
from .smoother_run import smoother_result
from .summary import build_summary

GC_YOUNG_THRESHOLD = 50_000
"""Allocations between two collections of the youngest generation during a replay."""


@dataclass
class ReplayResult:
    """What a replay produced, for the report (time histories decimated)."""

    summary: dict[str, Any]
    estimates: np.ndarray  # (n, len(CSV_COLUMNS)) decimated rows of estimates.csv
    innovations: dict[str, np.ndarray]  # output name -> (n, 5) INNOV_COLS
    nis: dict[str, np.ndarray]  # kind -> (n, 3) NIS_COLS
    truth: dict[str, Any] | None
    bag: Path
    params: dict[str, Any] = field(default_factory=dict)
    oem: Any = None  # method oem: the fit (core/oem.py OemFit), for the report


@dataclass
class OutputPass:
    """The pass that writes the outputs: its estimator, sequencer, recorder and sinks,
    what it read and how long it took (the relinearization's passes included)."""

    est: FlightEstimator
    seq: Sequencer
    rec: Recorder
    csv: CsvSink
    bag_sink: BagSink | None
    history: Reservoir
    counts: dict[str, int]
    read_s: float  # reading and decoding the bag in this pass (not its opening)
    loop_s: float  # the whole estimation: opening, reference passes and this pass
    cpu_s: float
    reference: ReferenceTrajectory | None
    passes_s: float  # the relinearization's reference passes


@dataclass
class Segment:
    """One bag of a replay (one maneuver): the open bag, its topics and counts."""

    path: Path
    obag: bagio.OpenBag
    info: dict[str, Any]
    topics: dict[str, str]  # input kind -> bag topic
    kind_of: dict[str, str]  # bag topic -> input kind
    wrong_type: dict[str, int] = field(default_factory=dict)
    """input kind -> messages on its topic of another type (not read; wrong_type)."""


@dataclass
class ReplayJob:
    """One replay, from its checked input to the committed output folder.

    Made by :meth:`create` (which checks the input in the order the errors are
    reported); :meth:`run` opens the bags and writes everything. Several bags are several
    maneuvers of one aircraft: one set of instrument errors over all of them, each its own
    start (Sequencer.new_segment between them). The bags' topics and counts are filled in
    by :meth:`run` once they are open; ``bag``, ``obag``, ``info``, ``topics`` and
    ``kind_of`` are the first bag's.
    """

    bag: Path
    out: Path
    params: dict[str, Any]
    kind_topics: dict[str, str]  # input kind -> remapped topic (absolute)
    out_topics: dict[str, str]  # output topic -> bag topic of the output bag
    truth: dict[str, Any] | None
    progress: bool = False
    report: bool = True
    write_bag: bool = True
    on_estimate: Callable[[Estimate], None] | None = None
    wall0: float = field(default_factory=time.perf_counter)
    method: str = "filter"  # METHODS: the recursive filter, or the output-error fit or the
    # smoother after it
    obag: bagio.OpenBag | None = None
    info: dict[str, Any] = field(default_factory=dict)
    open_s: float = 0.0  # opening the bag (it is reading it)
    topics: dict[str, str] = field(default_factory=dict)  # input kind -> bag topic
    kind_of: dict[str, str] = field(default_factory=dict)  # bag topic -> input kind
    total: int = 0  # input messages in the bag (the progress bar's 100 %)
    bag_ticks: int = 0  # ticks of the output bag
    more_bags: list[Path] = field(default_factory=list)  # the maneuvers after the first
    segments: list[Segment] = field(default_factory=list)  # every bag, once open
    warnings: list[str] = field(default_factory=list)
    """One-line warnings about the input (the command line prints them; summary.json)."""

    @property
    def bags(self) -> list[Path]:
        """Every bag of the replay, in the order they are fed."""
        return [self.bag, *self.more_bags]

    @classmethod
    def create(cls, bag: str | Path | list[str | Path], out_dir: str | Path,
               params: Mapping[str, Any] | None = None, filter_name: str | None = None,
               remap: Iterable[str] | Mapping[str, str] | None = None,
               truth: str | Path | None = None, progress: bool = False, force: bool = False,
               report: bool = True, write_bag: bool = True,
               on_estimate: Callable[[Estimate], None] | None = None,
               wall0: float | None = None, method: str = "filter") -> ReplayJob:
        """The job of :func:`replay_bag`'s arguments; ReplayError on bad input."""
        if method not in METHODS:
            raise ReplayError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
        bags = [Path(b) for b in bag] if isinstance(bag, list | tuple) else [Path(bag)]
        if not bags:
            raise ReplayError("no bag given")
        out = Path(out_dir)
        p = _params(params, filter_name)
        kind_topics, out_topics = parse_remaps(remap)
        for b in bags:
            if not b.exists():
                raise ReplayError(f"bag not found: {b}")
        if len({b.resolve() for b in bags}) < len(bags):
            raise ReplayError("the same bag is given twice")
        if len(bags) > 1 and p["relinearize"]:
            raise ReplayError("relinearize: true works on one bag; several bags are several "
                              "maneuvers: replay them without it")
        bag = bags[0]
        for b in bags:
            check_out_dir(out, b, force)
        truth_path = Path(truth) if truth is not None else (
            find_truth(bag) if len(bags) == 1 else None)
        if truth is not None and not Path(truth).is_file():
            raise ReplayError(f"truth file not found: {truth}")
        truth_data = load_truth(truth_path) if truth_path is not None else None
        return cls(bag, out, p, kind_topics, out_topics, truth_data, progress, report,
                   write_bag, on_estimate, time.perf_counter() if wall0 is None else wall0,
                   more_bags=bags[1:], method=method)

    def run(self) -> dict[str, Any]:
        """Open the bags, estimate, write and commit the outputs; returns the summary."""
        t_open = time.perf_counter()
        try:
            for path in self.bags:
                obag = bagio.OpenBag(path)  # opened once: its topics, then its messages
                self.segments.append(Segment(path, obag, {}, {}, {}))
                obag_info = obag.info()
                self.segments[-1].info = obag_info
        except bagio.BagError as err:
            self._close()
            raise ReplayError(bag_error_text(err)) from None
        first = self.segments[0]
        self.obag, self.info = first.obag, first.info
        self.open_s = time.perf_counter() - t_open
        try:
            return self._run_open()
        finally:
            self._close()

    def _close(self) -> None:
        for seg in self.segments:
            seg.obag.close()

    def _run_open(self) -> dict[str, Any]:
        p = self.params
        rate = float(p["publish_rate"])
        for seg in self.segments:
            info = seg.info
            seg.topics = plan_topics(info, self.kind_topics, bool(p["use_imu_orientation"]))
            seg.kind_of = {name: kind for kind, name in seg.topics.items()}
            for kind, other in wrong_type_connections(info, seg.topics).items():
                seg.wrong_type[kind] = sum(other.values())
                self.warnings.append(wrong_type_warning(seg.topics[kind], kind, other)
                                     + (f" in {seg.path}" if len(self.segments) > 1 else ""))
            self.total += sum(int(info["topics"][n]["count"]) for n in seg.kind_of)
            n_imu = int(info["topics"][seg.topics["imu"]]["count"])
            first = info.get("first_ns", info.get("start_ns")) or 0
            last = info.get("last_ns", info.get("end_ns")) or 0
            span = (last - first) * 1e-9
            self.bag_ticks += n_imu if rate == 0.0 else min(n_imu, int(span * rate) + 1)
        self.topics, self.kind_of = self.segments[0].topics, self.segments[0].kind_of

        tmp = make_tmp(self.out)
        reporters = self._start_report_processes()
        try:
            result = self._estimate(tmp)
            summary = result.summary
            summary["timing"]["replay_s"] = time.perf_counter() - self.wall0
            if self.report:
                self._render_report(tmp, result, reporters)
            write_json(tmp / SUMMARY_NAME, summary)
            commit(tmp, self.out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        finally:
            for reporter in reporters:
                reporter.close()
        return summary

    def _start_report_processes(self) -> list[Any]:
        """The report's child processes (report.ReportProcess, one per group of
        report.process_sheets(): matplotlib is imported while the estimation runs, the
        sheets are drawn in parallel), for the filter's report of a flight of more than
        REPORT_PROCESS_MIN_TICKS output ticks; none: in this process."""
        from . import report

        if (not self.report or self.method != "filter"
                or self.bag_ticks <= report.REPORT_PROCESS_MIN_TICKS):
            return []
        reporters = []
        for sheets in report.process_sheets():
            try:
                reporters.append(report.ReportProcess(sheets))
            except report.ReportProcessError:
                break  # the rest in this process
        return reporters

    def _render_report(self, tmp: Path, result: ReplayResult,
                       reporters: list[Any] | None = None) -> None:
        from . import report

        summary = result.summary
        t0 = time.perf_counter()
        if self.progress:
            sys.stderr.write("replay: rendering the report ...")
            sys.stderr.flush()
        try:
            if self.method == "oem":
                from .oem_report import render_report

                summary["report_files"] = render_report(tmp, result)
            else:
                summary["report_files"] = _filter_report(tmp, result, reporters or [])
        except Exception as err:  # a plot problem must not lose the estimates
            for f in [*tmp.glob("*.png"), tmp / REPORT_NAME]:
                f.unlink(missing_ok=True)
            summary["report_error"] = (one_line(str(err)) if isinstance(err, report.RenderError)
                                       else f"{type(err).__name__}: {one_line(str(err))}")
        finally:
            if self.progress:
                sys.stderr.write("\r" + " " * 40 + "\r")
                sys.stderr.flush()
        summary["timing"]["report_s"] = time.perf_counter() - t0

    def _estimate(self, tmp: Path) -> ReplayResult:
        """The output pass (after the reference passes if relinearizing) into ``tmp``."""
        p = self.params
        reference, passes_s = None, 0.0
        if p["relinearize"]:  # passes 1 and 2 (relinearize.py): no outputs, then this pass
            t_passes = time.perf_counter()
            reference = self._reference_passes()
            passes_s = time.perf_counter() - t_passes
        # oem, smoother: the filter pass first, its own outputs aside
        offline = self.method != "filter"
        est_class = {"filter": FlightEstimator, "oem": RecordingEstimator,
                     "smoother": SmoothingEstimator}[self.method]
        t_start = time.perf_counter()
        cpu_start = time.process_time()
        # the filter's pass first without the sequencer's checkpoints (nearly every bag is
        # in stamp order; they are read only to re-sequence a late sample): at the first
        # sample to re-sequence it starts again with them (the same estimates either way)
        keep = offline or self.on_estimate is not None
        while True:
            est = est_class(p, reference=reference)
            history = Reservoir(len(CSV_COLUMNS))
            bag_sink: BagSink | None = None
            try:
                with open(tmp / (FILTER_CSV_NAME if offline else CSV_NAME), "wb") as fh:
                    csv = CsvSink(fh, history, float(p["csv_rate"]))
                    try:
                        if self.write_bag and not offline:
                            bag_sink = BagSink(tmp / BAG_NAME, p, float(p["publish_rate"]),
                                               self.out_topics,
                                               in_child=bag_in_child(self.bag_ticks),
                                               input_var=est.model.input_var)
                        rec = Recorder(csv, FrameProbe() if offline else bag_sink,
                                       float(p["imu_gap_max"]), float(p["reorder_window"]))
                        seq, counts, read_s = feed(self, est, rec, self.on_estimate,
                                                   history=keep)
                        csv.close()
                    except BaseException:
                        csv.abort()  # its thread stops before the file is closed
                        raise
                rec.flush()
                if bag_sink is not None:
                    bag_sink.close()
            except HistoryNeeded:
                if bag_sink is not None:
                    bag_sink.abort()
                shutil.rmtree(tmp / BAG_NAME, ignore_errors=True)
                keep = True
                continue
            except BaseException:
                if bag_sink is not None:
                    bag_sink.abort()
                raise
            break
        # opening the bag is reading it
        loop_s = time.perf_counter() - t_start + self.open_s + passes_s
        cpu_s = time.process_time() - cpu_start
        if rec.last is None:
            raise ReplayError(_no_estimate_reason(seq, est, counts, self.topics))
        run = OutputPass(est, seq, rec, csv, bag_sink, history, counts, read_s, loop_s, cpu_s,
                         reference, passes_s)
        if self.method == "oem":
            return oem_result(self, tmp, run)
        if self.method == "smoother":
            return smoother_result(self, tmp, run)
        return ReplayResult(
            summary=build_summary(self, run),
            estimates=history.array(),
            innovations={k: r.array() for k, r in rec.innov.items()},
            nis={k: r.array() for k, r in rec.nis_hist.items()},
            truth=self.truth,
            bag=self.bag,
            params=p,
        )

    def _reference_passes(self) -> ReferenceTrajectory | None:
        """Passes 1 and 2 of ``relinearize``: the bag read twice through the same path; None
        if they give no estimate (the output pass then says why)."""
        n = [0]

        def one_pass(est: FlightEstimator, cb: Callable[[Estimate], None] | None) -> None:
            n[0] += 1
            if self.progress:
                sys.stderr.write(f"replay: relinearization pass {n[0]} of 3\n")
            feed(self, est, PassRecorder(), cb)

        try:
            return run_passes(self.params, one_pass)
        except NoEstimateError:
            return None  # the output pass reports why (the usual no-estimate reason)
        except RuntimeError as err:
            raise ReplayError(str(err)) from None


def replay_bag(
    bag: str | Path | list[str | Path],
    out_dir: str | Path,
    params: Mapping[str, Any] | None = None,
    filter_name: str | None = None,
    remap: Iterable[str] | Mapping[str, str] | None = None,
    truth: str | Path | None = None,
    progress: bool = False,
    force: bool = False,
    report: bool = True,
    write_bag: bool = True,
    on_estimate: Callable[[Estimate], None] | None = None,
    method: str = "filter",
) -> dict[str, Any]:
    """Replay ``bag`` (or a list of bags: several maneuvers of one aircraft, one set of
    instrument errors) and write the outputs into ``out_dir``; returns the summary dict.

    ``params``: parameter values (validated with the shared schema; missing ones
    take their defaults); ``filter_name`` overrides ``params["filter"]``;
    ``remap``: ``FROM:=TO`` rules; ``truth``: a truth.json (default: the one
    inside the bag folder, if any). ``on_estimate`` is called with every
    estimate (tests; the pass then keeps the sequencer's checkpoints from its start, so
    that it is never started again). ``method``: ``filter`` (the recursive filter),
    ``smoother`` (the filter pass, then the fixed-interval smoother, replay/smoother_run.py)
    or ``oem`` (the filter pass, then the batch output-error fit of the whole record,
    replay/oem_run.py).
    Raises ReplayError on bad input; nothing is left in ``out_dir`` then (an existing
    one is untouched). One replay writes ``out_dir`` at a time (outdir.out_lock: another
    one is refused at once).
    """
    wall0 = time.perf_counter()
    with _young_garbage_only(), out_lock(Path(out_dir)):
        job = ReplayJob.create(bag, out_dir, params, filter_name, remap, truth, progress,
                               force, report, write_bag, on_estimate, wall0, method)
        return job.run()


@contextlib.contextmanager
def _young_garbage_only() -> Iterator[None]:
    """The garbage collector during a replay: the objects that existed before it (the
    imported modules: numpy, numba, rosbags, ...) are kept out of its full collections
    (gc.freeze), as the node does after its start, and it collects the young objects
    after every GC_YOUNG_THRESHOLD allocations instead of 700: the replay makes millions
    of short-lived objects (freed by their reference counts), and the collector's scans
    took about 15 % of its time. Cycles made during the replay are still collected.
    Left alone when the caller has frozen objects itself."""
    if gc.get_freeze_count():
        yield
        return
    threshold = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(max(threshold[0], GC_YOUNG_THRESHOLD), *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


def _filter_report(tmp: Path, result: ReplayResult, reporters: list[Any]) -> list[str]:
    """The filter's report into ``tmp``: the sheets of each report process drawn there
    (in parallel), those of a process that failed and any others here, then report.html;
    the files written (report.html first, the sheets in report.SHEETS order)."""
    from . import report

    sent = []
    for rp in reporters:
        try:
            rp.send(tmp, result)
            sent.append(rp)
        except report.ReportProcessError:
            pass  # its sheets here instead
    files: list[str] = []
    done: set[str] = set()
    for rp in sent:
        try:
            files += rp.receive()  # RenderError: raised there, the same here
            done.update(rp.sheets or ())
        except report.ReportProcessError:
            pass
    rest = [name for name in report.SHEETS if name not in done]
    if rest:
        files += report.render_report(tmp, result, rest)
    order = {f"{name}.png": i for i, name in enumerate(report.SHEETS)}
    files.sort(key=order.__getitem__)
    return [*report.write_html(tmp, result, files), *files]


def _params(params: Mapping[str, Any] | None, filter_name: str | None) -> dict[str, Any]:
    try:
        p = resolve(None, dict(params or {}))
        if filter_name is not None:
            p = resolve(None, {**p, "filter": filter_name})
    except ParameterError as err:
        raise ReplayError(f"parameter {err}") from None
    return p


def _no_estimate_reason(seq: Sequencer, est: FlightEstimator, counts: Mapping[str, int],
                        topics: Mapping[str, str]) -> str:
    st = seq.stats
    usable = {k: st.processed.get(k, 0) for k in REQUIRED_KINDS}
    lacking = [topics.get(k, DEFAULT_TOPICS[k]) for k in REQUIRED_KINDS if usable[k] == 0]
    if lacking:
        return (f"no estimate: no usable messages on {', '.join(lacking)} "
                f"(read {dict(counts)}, rejected {st.rejected})")
    if not est.params.get("use.V", True):
        return ("no estimate: use.V is false, and the estimator starts from a measured "
                "airspeed (switch it off after the start, or use the airspeed)")
    return ("no estimate: the estimator never started (it needs an airspeed, an attitude and an "
            f"altitude before an IMU sample; skipped {est.counters.skipped})")
