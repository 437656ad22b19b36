"""The estimator's judgement of its own answer: ``ok``, ``suspect`` or ``failed``, with reasons.

A wrong answer with a warning is acceptable; a wrong answer without one is not. Every
finding below comes from what the estimator saw (its innovations, its events and its
estimate), never from a truth it cannot have; each has a level:

- ``failed``: no estimate, a measurement channel gated for more than half of its updates,
  an instrument error beyond FAILED_PRIOR_SIGMAS of its prior, an input topic with more
  than REJECTED_FAILED of its messages not used (its order, stamps or content; an IMU gap's
  drops excepted), and the whole flight implausible (core/screen.py's Plausibility): the
  mean specific force along body z of the wrong sign (an IMU upside down or its axes
  wrong), the airspeed below min_airspeed in more than AIRSPEED_LOW_FAILED of the air data,
  alpha or beta beyond a vane's range in more than VANE_OUT_FAILED of them.
- ``suspect``: a channel gated for more than REJECTED_SUSPECT of its updates, or an input
  topic with more than that share of its messages not used for another reason; the
  implausible shares above AIRSPEED_LOW_SUSPECT and VANE_OUT_SUSPECT; its NIS per
  dof above NIS_HIGH (the sigmas are too small for the innovations); its innovations
  correlated over seconds beyond what its sigmas cover, nis * tau (the innovations'
  variance over a whiteness bin relative to the predicted) above TAU_SUSPECT (model error
  that white-noise sigmas do not cover: an installation not described, a delay, unmodelled
  physics; health.py); its
  innovations following the output's own rate, |rate_z| above RATE_Z_SUSPECT (a time shift
  against the IMU that delay.* does not describe; health.py); an
  instrument error beyond SUSPECT_PRIOR_SIGMAS of its prior; a channel re-acquired after a
  lockout; a background relinearization that moved an element by more than SWAP_JUMP_SIGMA
  combined sigmas (of the estimate before and after), or an offline relinearized pass
  that moved an instrument error that far from the first pass's; ``latitude`` not given
  while a gyro bias's sigma is below 1 / EARTH_SUSPECT of the Earth rate (the gyro biases
  then hold the Earth's rotation, up to 7.3e-5 rad/s, moving with heading: more than
  EARTH_SUSPECT of their sigmas; a note from 1 sigma).
- ``note`` (the status stays): an IMU gap bridged, a stuck IMU, a forward time jump or
  several maneuvers (the motion states restarted, the instrument errors carried on);
  messages dropped for a fault of their own (spikes, corrupt, bad stamps, ...: NOTED_DROPS)
  below the suspect share; messages of another type refused (wrong_type, which never count
  as messages not used); a noise level estimated more than
  NOISE_RATIO_NOTE times off the configured one, innovations much smaller than the model
  expects (conservative sigmas), a background relinearization given up, messages not
  used because their channels are switched off (use.*).

The status is the worst level found; ``reasons`` lists every finding, worst first.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .models.earth import OMEGA_EARTH
from .names import INPUT_KINDS, OUTPUT_KIND

REJECTED_SUSPECT = 0.05
REJECTED_FAILED = 0.5
NIS_HIGH = 2.0
NIS_LOW = 0.1
TAU_SUSPECT = 5.0
RATE_Z_SUSPECT = 5.0
"""|rate_z| (core/health.py: innovations regressed on the output's rate) above which a
channel is said to be shifted in time against the IMU."""
SUSPECT_PRIOR_SIGMAS = 5.0
FAILED_PRIOR_SIGMAS = 10.0
SWAP_JUMP_SIGMA = 3.0
EARTH_SUSPECT = 3.0
"""Earth rate / a gyro bias's sigma above which an unset ``latitude`` makes it suspect."""
NOISE_RATIO_NOTE = 3.0
UPSIDE_DOWN_FZ = 0.3 * 9.80665
"""m/s^2: a mean specific force along body z (FRD, down) above it: upside down (level
flight gives about -g; sustained inverted flight would too, but no flight test is)."""
AIRSPEED_LOW_SUSPECT = 0.2
AIRSPEED_LOW_FAILED = 0.9
VANE_OUT_SUSPECT = 0.05
VANE_OUT_FAILED = 0.5
NOT_LOST = frozenset({"gate", "wrong_type", "switched_off"})
"""Drop reasons that are not messages lost: gated (judged per channel), messages of
another type (never this topic's data) and channels switched off (use.*, on purpose)."""
NOT_FAILING = frozenset({"gap", "time_jump", "malformed", "non_finite"})
"""Drop reasons that never make a topic failed: the IMU's gap is judged by itself, and
junk (bytes without the type's layout, NaN values) never was data: a flood of it beside
a complete stream leaves the estimate as good as without it (suspect above the share,
not failed)."""
NOTED_DROPS = ("spike", "stuck", "malformed", "bad_stamp", "non_finite", "out_of_range",
               "bad_quaternion", "late", "time_jump_hold", "queue_overflow", "duplicate",
               "ahead")
"""Drops of a fault of the message itself: listed as a note even when few."""
MIN_UPDATES = 50
"""Channel statistics over fewer updates are not judged."""

LEVELS = ("ok", "note", "suspect", "failed")



@dataclass
class Verdict:
    """``status`` (ok / suspect / failed) and the findings behind it, worst first."""

    status: str = "ok"
    findings: list[tuple[str, str]] = field(default_factory=list)
    """(level, text) pairs."""

    @property
    def reasons(self) -> list[str]:
        return [text for _, text in self.findings]

    def as_dict(self) -> dict[str, Any]:
        """The contract's ``{"status": ..., "reasons": [...]}`` (plus each reason's level)."""
        return {"status": self.status, "reasons": self.reasons,
                "levels": [level for level, _ in self.findings]}


@dataclass
class Facts:
    """What the verdict is judged on (all from the estimator's own view)."""

    initialized: bool
    channels: Mapping[str, Mapping[str, float]]
    """health.InnovationHealth.summary(): per output channel."""
    restarts: Mapping[str, int] = field(default_factory=dict)
    restart_events: Sequence[tuple[float, str]] = ()
    longest_gap_s: float = 0.0
    longest_jump_s: float = 0.0
    """The largest forward time jump (s)."""
    plausibility: Mapping[str, float] = field(default_factory=dict)
    """screen.Plausibility.summary(): whole-flight statistics of the inputs."""
    swap_jumps: Sequence[tuple[float, str, float]] = ()
    relinearized_moves: Sequence[tuple[str, float]] = ()
    """Offline relinearization (``relinearize``): how far the relinearized pass moved each
    instrument error from the first pass's, in the combined sigma of the two."""
    relinearize_cancelled: int = 0
    errors: Mapping[str, tuple[float, float, float, bool]] = field(default_factory=dict)
    """name -> (estimate, its prior mean, its prior sigma, estimated)."""
    noise: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    """output channel -> (noise sigma used at the end, configured sigma)."""
    t0: float = math.nan
    """Time of the first sample (s), to give event times from the start."""
    earth_unmodelled: Mapping[str, float] = field(default_factory=dict)
    """With ``latitude`` not given: each estimated gyro bias's sigma (rad/s); empty when
    the model includes the Earth's rotation."""
    dropped: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    """input kind -> reason -> messages not used (the accounting)."""
    messages: Mapping[str, int] = field(default_factory=dict)
    """input kind -> messages received."""
    missing: Mapping[str, int] = field(default_factory=dict)
    """input kind -> messages missing from its stream before the estimator (estimated from
    the gaps in its stamps: sequencer.RateWatch)."""

    def with_accounting(self, accounting: Mapping[str, Mapping[str, Any]]) -> None:
        """Take the message accounting (:func:`build_accounting`) into the facts."""
        self.dropped = {k: a["dropped"] for k, a in accounting.items()}
        self.messages = {k: a["messages"] for k, a in accounting.items()}
        self.missing = {k: int(a.get("missing_estimated", 0)) for k, a in accounting.items()}


def build_accounting(counts: Mapping[str, int], rejected: Mapping[str, Mapping[str, int]],
                     used: Mapping[str, int], dropped: Mapping[str, Mapping[str, int]],
                     pending: Mapping[str, int], missing: Mapping[str, int] | None = None
                     ) -> dict[str, dict[str, Any]]:
    """Per input kind: messages (read), used (entered the estimate), dropped by reason (the
    sequencer's rejections, the estimator's drops, and ``pending_at_end``: measurements
    still waiting when the data ended); messages == used + sum(dropped). A difference
    would show as ``unaccounted`` (the tests keep it absent). With ``missing`` (messages
    that never arrived, estimated from the gaps in each stream's stamps), each kind also
    has ``missing_estimated``: not among its messages, not in the sum."""
    out: dict[str, dict[str, Any]] = {}
    for k in INPUT_KINDS:
        reasons: dict[str, int] = {}
        for table in (rejected.get(k, {}), dropped.get(k, {})):
            for r, n in table.items():
                reasons[r] = reasons.get(r, 0) + int(n)
        if pending.get(k):
            reasons["pending_at_end"] = int(pending[k])
        n_msg, n_used = int(counts.get(k, 0)), int(used.get(k, 0))
        rest = n_msg - n_used - sum(reasons.values())
        if rest:
            reasons["unaccounted"] = rest
        out[k] = {"messages": n_msg, "used": n_used, "dropped": reasons}
        if missing is not None:
            out[k]["missing_estimated"] = int(missing.get(k, 0))
    return out


def judge(f: Facts) -> Verdict:
    """The verdict on the estimate described by ``f`` (see the module text)."""
    out: list[tuple[str, str]] = _plausibility(f.plausibility)  # the cause, when it is one
    if not f.initialized:
        out.append(("failed", "no estimate: the estimator never initialized (it needs the "
                              "IMU, air data with airspeed, altitude and attitude)"))
    for name, c in f.channels.items():
        n = c["updates"]
        if n < MIN_UPDATES:
            continue
        frac = c["rejected_fraction"]
        if frac > REJECTED_FAILED:
            out.append(("failed", f"{name}: {100 * frac:.0f} % of {n} measurements gated"))
        elif frac > REJECTED_SUSPECT:
            out.append(("suspect", f"{name}: {100 * frac:.1f} % of {n} measurements gated"))
        nis = c["nis"]
        if nis > NIS_HIGH:
            out.append(("suspect", f"{name}: innovations {nis:.2f} times their predicted "
                                   "variance (sigmas too small for the data)"))
        elif nis < NIS_LOW:
            out.append(("note", f"{name}: innovations {nis:.2f} of their predicted variance "
                                "(the model-error allowance is larger than these data "
                                "need: sigmas conservative)"))
        tau = c["tau"]
        # over a whiteness bin the innovations' variance is nis * tau times the predicted
        # one: what the sigmas fail to cover is that product, not tau alone (a channel whose
        # innovations are far smaller than predicted covers their colour)
        power = tau * nis if nis == nis else tau
        if power > TAU_SUSPECT:
            out.append(("suspect", f"{name}: innovations correlated over seconds (tau "
                                   f"{tau:.1f}, {power:.1f} times the predicted variance "
                                   "over 1 s): model error the sigmas do not cover "
                                   "(installation, delay, unmodelled physics); sigmas "
                                   f"informed by {name} may be up to {math.sqrt(power):.1f}x "
                                   "too small"))
        elif tau > TAU_SUSPECT:
            out.append(("note", f"{name}: innovations correlated over seconds (tau "
                                f"{tau:.1f}, {power:.2g} times the predicted variance over "
                                "1 s): " + (f"sigmas informed by {name} may be up to "
                                            f"{math.sqrt(power):.1f}x too small"
                                            if power > 1.0 else "the sigmas cover it")))
        rate_z = c.get("rate_z", math.nan)
        if abs(rate_z) > RATE_Z_SUSPECT:
            kind = OUTPUT_KIND.get(name, name)
            out.append(("suspect", f"{name}: innovations follow the rate of {name} (z "
                                   f"{rate_z:.1f}): {name} looks {c['shift_ms']:.0f} ms "
                                   f"{'late' if c['shift_ms'] > 0 else 'early'} against the "
                                   f"IMU after the errors took up what they could (a delay "
                                   f"delay.{kind} does not describe, or dynamics the model "
                                   "lacks); errors may be off by more than their sigmas"))
    for name, (value, mean, sigma, estimated) in f.errors.items():
        if not (estimated and sigma > 0.0):
            continue
        k = abs(value - mean) / sigma
        if k > FAILED_PRIOR_SIGMAS:
            out.append(("failed", f"{name} = {value:.4g}: {k:.1f} prior sigmas from its "
                                  "prior (implausible)"))
        elif k > SUSPECT_PRIOR_SIGMAS:
            out.append(("suspect", f"{name} = {value:.4g}: {k:.1f} prior sigmas from its "
                                   "prior"))
    out += _earth_rate(f.earth_unmodelled)
    t0 = f.t0 if math.isfinite(f.t0) else 0.0
    for reason, count in f.restarts.items():
        times = [t - t0 for t, r in f.restart_events if r == reason]
        at = (" at " + ", ".join(f"{t:.1f}" for t in times[:5]) + " s") if times else ""
        if reason.startswith("lockout:"):
            out.append(("suspect", f"{reason[8:]}: gated for too long {count} time(s){at}: "
                                   "re-acquired (motion states restarted)"))
        elif reason == "gap":
            out.append(("note", f"{count} IMU gap(s) bridged{at} (longest {f.longest_gap_s:.1f}"
                                " s): motion states restarted, instrument errors carried on"))
        elif reason == "stuck":
            out.append(("note", f"IMU stuck (one sample repeated) {count} time(s){at}: those "
                                "samples dropped, motion states restarted after it, "
                                "instrument errors carried on"))
        elif reason == "time_jump_forward":
            out.append(("note", f"stamps jumped forward on every input {count} time(s){at} "
                                f"(by up to {f.longest_jump_s:.4g} s): motion states "
                                "restarted, instrument errors carried on"))
        elif reason == "maneuver":
            out.append(("note", f"{count + 1} maneuvers analysed together: one set of "
                                "instrument errors, each maneuver its own start"))
        else:
            out.append(("note", f"motion states restarted ({reason}) {count} time(s){at}"))
    for kind, reasons in f.dropped.items():
        n = f.messages.get(kind, 0)
        lost = sum(v for r, v in reasons.items() if r not in NOT_LOST)
        failing = sum(v for r, v in reasons.items() if r not in NOT_LOST | NOT_FAILING)
        what = ", ".join(f"{r} {v}" for r, v in sorted(reasons.items()) if r not in NOT_LOST)
        if n >= MIN_UPDATES and failing > REJECTED_FAILED * n:
            out.append(("failed", f"{kind}: {100 * lost / n:.1f} % of {n} messages not used "
                                  f"({what})"))
        elif n >= MIN_UPDATES and lost > REJECTED_SUSPECT * n:
            out.append(("suspect", f"{kind}: {100 * lost / n:.1f} % of {n} messages not used "
                                   f"({what})"))
        else:
            faults = [(r, reasons[r]) for r in NOTED_DROPS if reasons.get(r)]
            if faults:
                out.append(("note", f"{kind}: " + ", ".join(f"{v} {r}" for r, v in faults)
                                    + " message(s) dropped"))
        if reasons.get("wrong_type"):
            out.append(("note", f"{kind}: {reasons['wrong_type']} message(s) of another type "
                                "than the contract's refused (wrong_type)"))
        if reasons.get("switched_off"):
            out.append(("note", f"{kind}: {reasons['switched_off']} of {n} messages not used: "
                                "their channels are switched off (use.*)"))
    for kind, n_missing in f.missing.items():
        n = f.messages.get(kind, 0)
        if n_missing and n >= MIN_UPDATES:
            level = "suspect" if n_missing > REJECTED_SUSPECT * n else "note"
            out.append((level, f"{kind}: about {n_missing} messages missing from the stream "
                               "(gaps in its stamps): lost before the estimator (a recorder, "
                               "transport or queue overloaded?)"))
    swaps: dict[float, list[str]] = {}  # one finding per swap, its moves most first
    for t, name, jump in f.swap_jumps:
        if jump > SWAP_JUMP_SIGMA:
            swaps.setdefault(t, []).append(f"{name} by {jump:.1f}")
    for t, moves in swaps.items():
        out.append(("suspect", f"background relinearization at {t - t0:.1f} s moved "
                               f"{', '.join(moves)} combined sigmas: the estimate depends "
                               "on where the model is linearized (a start far from the "
                               "answer, or nonlinear errors the data do not pin down), "
                               "more than its sigmas say"))
    moved = sorted(((j, n) for n, j in f.relinearized_moves if j > SWAP_JUMP_SIGMA),
                   reverse=True)
    if moved:
        out.append(("suspect", "the relinearized pass moved "
                               + ", ".join(f"{n} by {j:.1f}" for j, n in moved)
                               + " combined sigmas from the first pass's: the estimate "
                               "depends on where the model is linearized (nonlinear errors "
                               "the data do not pin down), more than its sigmas say"))
    if f.relinearize_cancelled:
        out.append(("note", "background relinearization given up (the motion states "
                            "restarted before it finished)"))
    for name, (used, configured) in f.noise.items():
        if configured > 0.0 and used > 0.0:
            ratio = used / configured
            if ratio > NOISE_RATIO_NOTE or ratio < 1.0 / NOISE_RATIO_NOTE:
                out.append(("note", f"noise of {name} estimated at {used:.3g} "
                                    f"({ratio:.2g}x the configured {configured:.3g})"))
    out.sort(key=lambda item: -LEVELS.index(item[0]))  # stable: the order above within a level
    worst = max((LEVELS.index(level) for level, _ in out), default=0)
    status = "ok" if worst <= 1 else LEVELS[worst]
    return Verdict(status, out)


def _earth_rate(gyro_sigma: Mapping[str, float]) -> list[tuple[str, str]]:
    """``latitude`` not given: the finding when a gyro bias is known better than the Earth
    rate that it then holds (see the module text)."""
    ratios = {n: OMEGA_EARTH / s for n, s in gyro_sigma.items() if s > 0.0}
    worst = max(ratios.values(), default=0.0)
    if worst <= 1.0:
        return []
    which = ", ".join(f"{k:.0f} ({n})" for n, k in sorted(ratios.items(), key=lambda i: -i[1])
                      if k > 1.0)
    return [("suspect" if worst > EARTH_SUSPECT else "note",
             f"latitude not given: the gyro biases hold the Earth's rotation (up to "
             f"{OMEGA_EARTH:.3g} rad/s, moving with heading), which is up to {which} of their "
             "sigmas: set latitude (deg) for flights on the Earth")]


def _plausibility(p: Mapping[str, float]) -> list[tuple[str, str]]:
    """Findings on the whole flight's plausibility (screen.Plausibility.summary())."""
    out: list[tuple[str, str]] = []
    if not p:
        return out
    n = int(p.get("imu_samples", 0))
    fz = float(p.get("mean_fz", math.nan))
    if n >= MIN_UPDATES and fz > UPSIDE_DOWN_FZ:
        out.append(("failed", f"IMU upside down or its axes wrong: the mean specific force "
                              f"along body z (FRD, down) is {fz:+.2f} m/s^2 over {n} samples, "
                              "where flight gives about -9.8 (check the mounting and "
                              "imu_frame: flu or frd)"))
    n = int(p.get("airspeed_samples", 0))
    low = float(p.get("airspeed_low_share", math.nan))
    if n >= MIN_UPDATES and low > AIRSPEED_LOW_SUSPECT:
        level = "failed" if low > AIRSPEED_LOW_FAILED else "suspect"
        out.append((level, f"airspeed near zero: V below min_airspeed in {100 * low:.0f} % of "
                           f"{n} air data (pitot not connected or blocked, V in another "
                           "field, or on the ground)"))
    for name in ("alpha", "beta"):
        n = int(p.get(f"{name}_samples", 0))
        out_share = float(p.get(f"{name}_out_share", math.nan))
        if n >= MIN_UPDATES and out_share > VANE_OUT_SUSPECT:
            level = "failed" if out_share > VANE_OUT_FAILED else "suspect"
            out.append((level, f"{name} beyond a vane's range (|{name}| > 0.7 rad, 40 deg) in "
                               f"{100 * out_share:.0f} % of {n} air data (a vane stuck at its "
                               "stop, or degrees given as radians)"))
    return out
