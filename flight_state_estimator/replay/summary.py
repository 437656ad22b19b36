"""The replay's summary: summary.json's content and the one line printed at the end."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.names import AUG_NAMES, ERROR_NAMES, OUTPUT_NAMES
from ..core.verdict import build_accounting, judge
from ..params.schema import PARAMETERS
from ..ros.convert import DEFAULT_TOPICS
from .inputs import REQUIRED_KINDS
from .outdir import BAG_NAME, CSV_NAME, SUMMARY_NAME

if TYPE_CHECKING:
    from .pipeline import OutputPass, ReplayJob


def by_name(values: np.ndarray) -> dict[str, float]:
    """An augmented-state vector (N_AUG,) as {name: float} in AUG_NAMES order."""
    return {n: float(values[i]) for i, n in enumerate(AUG_NAMES)}


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def build_summary(job: ReplayJob, run: OutputPass) -> dict[str, Any]:
    """summary.json of a replay: all but the report's entries and the total replay time."""
    p, bag, topics, truth = job.params, job.bag, job.topics, job.truth
    counts, seq, est, rec, csv, bag_sink = (run.counts, run.seq, run.est, run.rec, run.csv,
                                            run.bag_sink)
    loop_s, read_s = run.loop_s, run.read_s + job.open_s
    e = rec.last
    assert e is not None and rec.first_t is not None
    sig = e.sigma()
    final, sigma = by_name(e.z), by_name(sig)
    st = seq.stats
    c = est.counters
    topic_name = {k: DEFAULT_TOPICS[k] for k in REQUIRED_KINDS}
    rejected: dict[str, int] = {}
    detail: dict[str, dict[str, int]] = {}
    for k in REQUIRED_KINDS:
        reasons = dict(st.rejected.get(k, {}))
        gate = int(c.rejected_gate.get(k, 0))
        if gate:
            reasons["gate"] = gate
        detail[topic_name[k]] = reasons
        rejected[topic_name[k]] = int(sum(reasons.values()))
    duration = float(rec.last_t - rec.first_t) if rec.last_t is not None else 0.0
    accounting = build_accounting(counts, st.rejected, c.used, c.dropped, est.pending(),
                                  st.missing)
    facts = est.facts()
    facts.with_accounting(accounting)
    verdict = judge(facts)
    noise_used = est.noise_sigma()
    summary: dict[str, Any] = {
        "filter": str(p["filter"]),
        "method": job.method,
        "final": final,
        "sigma": sigma,
        "messages": {topic_name[k]: int(counts[k]) for k in REQUIRED_KINDS},
        "rejected": rejected,
        "nis": {k: s.as_dict() for k, s in rec.nis.items()},
        "runtime_s": loop_s,
        "verdict": verdict.as_dict(),
        "accounting": {topic_name[k]: a for k, a in accounting.items()},
        "channels": {name: {k: _finite_or_none(v) if isinstance(v, float) else v
                            for k, v in c_stats.items()}
                     for name, c_stats in facts.channels.items()},
        "noise": {n: {"used": float(noise_used[i]),
                      "configured": float(p[f"noise.{n}"])} for i, n in enumerate(OUTPUT_NAMES)},
        "restarts": {"count": dict(c.restarts),
                     "events": [[float(t), r] for t, r in c.restart_events]},
        "maneuvers": [str(b) for b in job.bags],
        "bag": str(bag),
        "topics": {topic_name[k]: topics.get(k) for k in REQUIRED_KINDS},
        "t_start": float(rec.first_t),
        "t_end": float(rec.last_t),
        "duration_s": duration,
        "realtime_factor": (duration / loop_s) if loop_s > 0 else None,
        "estimates": csv.rows,
        "rejected_detail": detail,
        "skipped": {k: int(v) for k, v in c.skipped.items()},
        "updates": {k: int(v) for k, v in c.updates.items()},
        "imu_gaps": {"count": rec.n_gaps, "longest_s": rec.longest_gap,
                     "threshold_s": float(p["imu_gap_max"]), "gaps": rec.gaps},
        "sequencing": {"reordered": int(st.reordered), "time_jumps": int(st.time_jumps),
                       "time_jumps_forward": int(c.time_jumps_forward),
                       "unreported_estimates": int(st.unreported),
                       "late_estimates": int(st.late_reported),
                       "hold_max_s": float(st.hold_max_s),
                       "hold_episodes": int(st.held_episodes),
                       "resets": int(st.resets), "events": rec.events},
        "refused_nonfinite": int(c.refused_nonfinite),
        "background_relinearized": int(c.relinearized),
        "background_relinearize_rejected": int(c.relinearize_rejected),
        "timing": {"read_s": read_s, "csv_s": csv.seconds,
                   "bag_s": bag_sink.seconds if bag_sink else 0.0,
                   "bag_writer_process_s": bag_sink.child_seconds if bag_sink else 0.0,
                   "estimate_s": loop_s - read_s - csv.seconds
                   - (bag_sink.seconds if bag_sink else 0.0)},
        "outputs": {"csv": CSV_NAME, "summary": SUMMARY_NAME, "bag": BAG_NAME},
        "output_bag": {"rate_hz": float(p["publish_rate"]),
                       "messages_per_topic": bag_sink.count if bag_sink else 0},
        "params": {k: v for k, v in p.items() if not _is_default(k, v)},
        "sigma_over_prior": {n: sigma[n] / float(p[f"prior_sigma.{n}"]) for n in ERROR_NAMES},
    }
    if truth is not None:
        tv = truth["errors"]
        summary["truth"] = {n: tv[n] for n in ERROR_NAMES if n in tv}
        es: dict[str, float | None] = {}
        for n, v in summary["truth"].items():
            s = sigma[n]
            d = final[n] - v
            es[n] = _finite_or_none(d / s) if s > 0 else (0.0 if d == 0 else None)
        summary["error_sigma"] = es
        summary["truth_file"] = truth.get("_path")
    summary["timing"]["cpu_s"] = run.cpu_s
    reference = run.reference
    summary["passes"] = 3 if reference is not None else 1
    summary["timing"]["reference_passes_s"] = run.passes_s
    if reference is not None and reference.first_pass is not None:
        z1, s1 = reference.first_pass  # what the single pass gave, for comparison
        summary["first_pass"] = {"final": by_name(z1), "sigma": by_name(s1)}
    summary["timing"]["csv_thread_s"] = csv.thread_seconds
    if bag_sink is None:
        summary["outputs"].pop("bag")
    if job.warnings:
        summary["warnings"] = list(job.warnings)
    return summary


def _default(name: str) -> Any:
    spec = PARAMETERS.get(name)
    return spec.default if spec is not None else None


def _is_default(name: str, value: Any) -> bool:
    """``value`` is the parameter's default (an unset float, NaN, is its unset default)."""
    d = _default(name)
    if isinstance(value, float) and isinstance(d, float) and math.isnan(value):
        return math.isnan(d)
    return bool(value == d)


def summary_line(summary: Mapping[str, Any], out: str | Path) -> str:
    """The one-line summary printed at the end."""
    dur = summary["duration_s"]
    rt = summary["runtime_s"]
    n = sum(summary["messages"].values())
    rej = sum(summary["rejected"].values())
    how = summary["filter"] if summary.get("method", "filter") == "filter" else (
        f"{summary['method']} (after {summary['filter']})")
    text = (f"replay: {dur:.1f} s flight, {n} messages ({rej} rejected), "
            f"{how} in {rt:.1f} s ({dur / rt if rt > 0 else 0:.0f}x real time)")
    if "error_sigma" in summary:
        es = summary["error_sigma"]
        ok = sum(1 for v in es.values() if v is not None and abs(v) <= 3.0)
        text += f"; {ok}/{len(es)} errors within 3 sigma of truth"
    if summary["imu_gaps"]["count"]:
        text += f"; {summary['imu_gaps']['count']} IMU gaps"
    v = summary.get("verdict")
    if v is not None:
        text += f"; verdict {v['status']}"
        worst = [r for r, lv in zip(v["reasons"], v["levels"], strict=True) if lv == v["status"]]
        if worst and v["status"] != "ok":
            text += f" ({worst[0]}" + (f"; +{len(worst) - 1} more" if len(worst) > 1 else "") + ")"
    return text + f" -> {out}"
