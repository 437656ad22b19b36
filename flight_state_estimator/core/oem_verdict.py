"""The verdict on an output-error fit: :func:`.verdict.judge`'s findings plus the fit's own.

From :func:`.verdict.judge` (on the fit's facts): errors far from their priors, the noise
estimated off the configured one, several maneuvers. The fit adds:

- ``suspect``: it did not converge; residuals so coloured that the coloured-residual
  sigma (as computed) of an error the data inform (sigma below INFORMED_FRACTION of its
  prior) is more than COLOURED_SUSPECT times its Cramer-Rao bound: model error the
  output-error model cannot take (an installation not described, a delay, unmodelled
  physics, noisy IMU inputs acting as process noise); the sigmas allow for it
  statistically, the estimates may still carry its bias.
- ``note``: the same between COLOURED_NOTE and COLOURED_SUSPECT; a residual channel with
  lag-1 autocorrelation above LAG1_NOTE.
- ``note``: the IMU noise's share (the IMU's own noise at the configured ``noise.ax`` ...
  ``noise.r``, which the output-error model takes as exact; core/oem.py ``cov_imu``) is
  more than IMU_DOMINANT of the variance of an informed error's sigma: sigma covers it,
  and is then as right as those settings.
- ``note``: model error measured in the residuals (the model-error level k > 0,
  core/oem_level.py): the sigmas include a process-noise share at k x process_noise.*;
  the errors whose sigma it makes most of are named.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from .names import ERROR_NAMES, OUTPUT_NAMES
from .oem import OemFit
from .verdict import LEVELS, Facts, Verdict, judge

COLOURED_SUSPECT = 3.0
COLOURED_NOTE = 1.5
INFORMED_FRACTION = 0.5
LAG1_NOTE = 0.5
IMU_DOMINANT = 0.5
"""The IMU noise's share of an error's variance above which the verdict notes it."""


def coloured_ratio(fit: OemFit) -> dict[str, float]:
    """Per estimated error: coloured-residual sigma (as computed) / Cramer-Rao sigma."""
    sig, cr = fit.error_sigmas("coloured"), fit.error_sigmas("cramer_rao")
    return {ERROR_NAMES[e]: float(sig[e] / cr[e]) if cr[e] > 0 else math.nan
            for e in fit.free.tolist()}


def fit_findings(fit: OemFit, prior_sigma: Mapping[str, float]) -> list[tuple[str, str]]:
    """The fit's own findings (level, text), see the module text."""
    out: list[tuple[str, str]] = []
    if not fit.converged:
        out.append(("suspect", f"output-error fit not converged in {fit.iterations} "
                               f"iterations (last step {fit.step_ratio:.2g} of its "
                               "Cramer-Rao sigma)"))
    sig = fit.error_sigmas()
    ratio = coloured_ratio(fit)
    informed = {n: k for n, k in ratio.items()
                if math.isfinite(k) and sig[ERROR_NAMES.index(n)]
                < INFORMED_FRACTION * float(prior_sigma[n])}
    worst = sorted(informed.items(), key=lambda item: -item[1])
    lag = ", ".join(f"{OUTPUT_NAMES[c]} {fit.lag1[c]:.2f}" for c in range(len(OUTPUT_NAMES))
                    if math.isfinite(fit.lag1[c]))
    if worst and worst[0][1] > COLOURED_NOTE:
        level = "suspect" if worst[0][1] > COLOURED_SUSPECT else "note"
        over = [f"{n} {k:.1f}x" for n, k in worst if k > COLOURED_NOTE][:5]
        text = ("residuals strongly coloured: model error the output-error model cannot "
                "take" if level == "suspect" else "residuals coloured")
        out.append((level, f"{text} (lag-1 autocorrelation {lag}); coloured-residual sigmas "
                           f"over their Cramer-Rao bound: {', '.join(over)}"
                           + ("; the estimates may carry the model error's bias"
                              if level == "suspect" else "")))
    imu = fit.error_sigmas("imu_noise")
    by_imu = sorted(((n, (imu[ERROR_NAMES.index(n)] / sig[ERROR_NAMES.index(n)]) ** 2)
                     for n in informed), key=lambda item: -item[1])
    mostly = [f"{n} ({100.0 * k:.0f} %)" for n, k in by_imu if k > IMU_DOMINANT]
    if mostly:
        more = f" and {len(mostly) - 5} more" if len(mostly) > 5 else ""
        out.append(("note", f"sigma of {', '.join(mostly[:5])}{more} is mostly the IMU noise's "
                            "share (of the variance) at the configured noise.*: it is as "
                            "right as noise.ax ... noise.r"))
    me = fit.model_error
    if me.level > 0.0:
        proc = fit.error_sigmas("process_noise")
        share = sorted(((n, proc[ERROR_NAMES.index(n)] / sig[ERROR_NAMES.index(n)])
                        for n in informed), key=lambda item: -item[1])
        most = ", ".join(f"{n} {k:.2f}" for n, k in share[:3])
        out.append(("note", f"model error in the residuals (lag-1 autocorrelation {lag}; "
                            f"{me.significance:.0f} standard errors above white noise): "
                            "sigma includes a process-noise share at "
                            f"{me.level:.3g} x process_noise.*"
                            + (f" (share / sigma: {most})" if most else "")))
    high = [OUTPUT_NAMES[c] for c in range(len(OUTPUT_NAMES))
            if math.isfinite(fit.lag1[c]) and fit.lag1[c] > LAG1_NOTE]
    if high and not (worst and worst[0][1] > COLOURED_NOTE):
        out.append(("note", f"residuals of {', '.join(high)} correlated from sample to "
                            f"sample (lag-1 autocorrelation {lag})"))
    return out


def with_findings(v: Verdict, extra: Sequence[tuple[str, str]]) -> Verdict:
    """The verdict v with more findings: worst first, the status the worst level."""
    out = [*v.findings, *extra]
    out.sort(key=lambda item: -LEVELS.index(item[0]))
    worst = max((LEVELS.index(level) for level, _ in out), default=0)
    return Verdict("ok" if worst <= 1 else LEVELS[worst], out)


def _gyro_sigmas(fit: OemFit, params: Mapping[str, object]) -> dict[str, float]:
    """Without ``latitude``: the fit's sigma (rad/s) of each estimated gyro bias."""
    if math.isfinite(float(params["latitude"])):  # type: ignore[arg-type]
        return {}
    sig = fit.error_sigmas()
    return {n: float(sig[ERROR_NAMES.index(n)]) for n in ("bias_p", "bias_q", "bias_r")
            if bool(params["estimate." + n])}


def oem_verdict(fit: OemFit, params: Mapping[str, object],
                restarts: Mapping[str, int] | None = None,
                restart_events: Sequence[tuple[float, str]] = (), t0: float = math.nan
                ) -> Verdict:
    """The verdict on the fit: judge() on its facts (errors, noise, maneuvers) plus
    :func:`fit_findings`. ``restarts``: the filter pass's restarts (maneuvers, gaps)."""
    prior = {n: float(params["prior_sigma." + n]) for n in ERROR_NAMES}
    errors = {n: (float(fit.errors[i]), float(params["initial." + n]), prior[n],
                  bool(params["estimate." + n])) for i, n in enumerate(ERROR_NAMES)}
    noise = {n: (float(np.sqrt(fit.R[c])), float(params["noise." + n]))
             for c, n in enumerate(OUTPUT_NAMES) if math.isfinite(fit.R[c])}
    facts = Facts(initialized=True, channels={}, restarts=dict(restarts or {}),
                  restart_events=list(restart_events), errors=errors, noise=noise, t0=t0,
                  earth_unmodelled=_gyro_sigmas(fit, params))
    return with_findings(judge(facts), fit_findings(fit, prior))
