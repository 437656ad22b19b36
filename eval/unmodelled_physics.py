"""What physics the model lacks does to the default estimator, and what remedies it.

Real flight-test data carry effects that the paper's model (eq. 19-21) and the
simulator's default flights do not: an air-data boom away from the IMU, late sensors,
pressure altitude on a day off the standard atmosphere, wind, the Earth's rotation. This
script flies the same seeded 180 s flights (open-loop disturbance K = 1, the model error
that ``process_noise.*`` allows for) with one such effect each, and runs the default
``ekf`` without and with the remedy (a parameter that describes the effect), recording
for the 18 instrument errors at the end of the flight:

- the number of (flight, error) pairs more than 3 sigma from the truth (expected
  0.27 % of them, 0.5 per 10 flights, if the sigmas are right);
- the largest |error| / sigma;
- the mean of (error / sigma)^2 over all pairs (1 if the sigmas are right);
- the remedy's cost in sigma: geometric mean over errors and flights of sigma with the
  remedy / sigma without it.

Writes ``eval/results/unmodelled_physics.json`` and ``docs/results/unmodelled_physics.md``.

Usage: ``.venv/bin/python eval/unmodelled_physics.py --runs 10 --jobs 2``
(``--report-only`` rewrites the doc from the json).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from flight_state_estimator.core.frames import dcm_from_euler  # noqa: E402
from flight_state_estimator.core.names import ERROR_NAMES, N_STATE  # noqa: E402
from flight_state_estimator.params import schema as pr  # noqa: E402
from flight_state_estimator.sim import analysis as an  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402

RESULTS = ROOT / "eval" / "results" / "unmodelled_physics.json"
DOC = ROOT / "docs" / "results" / "unmodelled_physics.md"
DURATION = 180.0
EARTH_RATE = 7.292115e-5  # rad/s
BOOM = (5.0, 0.5, 0.3)  # m, body FLU
DELAYS = {"air_data": 0.05, "attitude": 0.02, "altitude": 0.1}  # s
WIND = (8.0, -6.0, 0.0)  # m/s, NED

# case -> (what it is, simulator options, in-memory edit or None,
#          parameters without the remedy, parameters with it; None: no remedy)
CASES: dict[str, tuple[str, dict[str, Any], str | None, dict[str, Any],
                       dict[str, Any] | None]] = {
    "none": ("the default flights (the model's physics)", {}, None,
             {"altitude_scale_sigma": 0.0}, {}),
    "boom": (f"air-data sensor at {BOOM} m (FLU) from the IMU",
             {"air_data_position": BOOM}, None, {},
             {f"air_data_position.{c}": v for c, v in zip("xyz", BOOM, strict=True)}),
    "delays": ("air data 50 ms, attitude 20 ms, altitude 100 ms late",
               {"delays": DELAYS}, None, {}, {f"delay.{k}": v for k, v in DELAYS.items()}),
    "altitude +5%": ("pressure altitude's changes 5 % larger than the height's (ISA - 15 K)",
                     {"altitude_scale": 0.05}, None, {"altitude_scale_sigma": 0.0}, {}),
    "altitude -5%": ("pressure altitude's changes 5 % smaller (ISA + 15 K)",
                     {"altitude_scale": -0.05}, None, {"altitude_scale_sigma": 0.0}, {}),
    "wind": (f"constant wind {WIND} m/s NED", {"wind": WIND}, None, {}, None),
    "earth rate": ("gyros measure the Earth's rotation too (45 deg N)", {}, "earth_rate",
                   {}, None),
    "upwash 5%": ("the alpha vane reads 1.05 alpha (upwash), the beta vane 1.05 beta", {},
                  "upwash", {}, None),
    "IMU misaligned 0.5 deg": ("the IMU's axes pitched 0.5 deg against the body axes of the "
                               "vanes and the attitude", {}, "misalignment", {}, None),
}
"""For the altitude cases "without" is altitude_scale_sigma = 0 and "with" the default
(0.05): the remedy is the default allowance. For "none" the same pair shows what the
allowance costs when there is nothing to allow for."""


def _earth_rate(result: Any, lat_deg: float = 45.0) -> None:
    """Add the Earth's rate (NED (W cos L, 0, -W sin L)) in body axes to the gyros."""
    lat = math.radians(lat_deg)
    w_ned = np.array([EARTH_RATE * math.cos(lat), 0.0, -EARTH_RATE * math.sin(lat)])
    st = result.state
    c_nb = dcm_from_euler(st[:, 6], st[:, 3], st[:, 4])
    w_body = np.einsum("nji,j->ni", c_nb, w_ned)
    scale = np.array([result.errors[f"scale_{k}"] for k in ("p", "q", "r")])
    result.samples["imu"]["meas"][:, 3:6] += (1.0 + scale) * w_body


def _upwash(result: Any, k: float = 0.05) -> None:
    """alpha and beta vanes that read (1 + k) times the flow angle (bias and noise kept)."""
    d = result.samples["air_data"]
    d["meas"][:, 1:3] += k * d["true"][:, 1:3]


def _misalignment(result: Any, angle_deg: float = 0.5) -> None:
    """The IMU's specific force and rates measured in axes pitched by angle_deg."""
    e = math.radians(angle_deg)
    c, s = math.cos(e), math.sin(e)
    rot = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # body -> IMU axes
    d = result.samples["imu"]
    true = d["true"]
    scale = np.array([result.errors[f"scale_{k}"] for k in ("ax", "ay", "az", "p", "q", "r")])
    for sl in (slice(0, 3), slice(3, 6)):
        d["meas"][:, sl] += (1.0 + scale[sl]) * (true[:, sl] @ rot.T - true[:, sl])


EDITS = {"earth_rate": _earth_rate, "upwash": _upwash, "misalignment": _misalignment}


def _z_and_sigma(result: Any, overrides: dict[str, Any]) -> tuple[list[float], list[float]]:
    p = dict(pr.defaults(), **overrides)
    run = an.run_filter(result, p)
    return (run.err[-1, N_STATE:] / run.sigma[-1, N_STATE:]).tolist(), \
        run.sigma[-1, N_STATE:].tolist()


def one_run(job: tuple[str, int]) -> dict[str, Any]:
    case, seed = job
    _, sim_opts, edit, without, with_ = CASES[case]
    cfg = sim.SimConfig(duration=DURATION, seed=seed, disturbance=sim.default_disturbance(1.0),
                        disturbance_feedback=False, **sim_opts)
    result = sim.simulate_flight(cfg)
    if edit is not None:
        EDITS[edit](result)
    out: dict[str, Any] = {"case": case, "seed": seed}
    out["without_z"], out["without_sigma"] = _z_and_sigma(result, without)
    if with_ is not None:
        out["with_z"], out["with_sigma"] = _z_and_sigma(result, with_)
    return out


def _stats(z: np.ndarray) -> dict[str, Any]:
    a = np.abs(z)
    i, j = np.unravel_index(int(np.argmax(a)), a.shape)
    return {"n_out": int((a > 3.0).sum()), "pairs": int(a.size),
            "worst": float(z[i, j]), "worst_name": ERROR_NAMES[j],
            "mean_z2": float((z * z).mean())}


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for case in CASES:
        rs = [r for r in runs if r["case"] == case]
        if not rs:
            continue
        d: dict[str, Any] = {"runs": len(rs), "without": _stats(np.array([r["without_z"]
                                                                         for r in rs]))}
        if "with_z" in rs[0]:
            d["with"] = _stats(np.array([r["with_z"] for r in rs]))
            ratio = np.array([r["with_sigma"] for r in rs]) / np.array([r["without_sigma"]
                                                                       for r in rs])
            d["sigma_ratio_gm"] = float(np.exp(np.log(ratio).mean()))
            per = np.exp(np.log(ratio).mean(axis=0))
            k = int(np.argmax(per))
            d["sigma_ratio_max"], d["sigma_ratio_max_name"] = float(per[k]), ERROR_NAMES[k]
        out[case] = d
    return out


def _cell(s: dict[str, Any]) -> str:
    return (f"{s['n_out']} / {s['pairs']} | {s['worst']:+.1f} (`{s['worst_name']}`) | "
            f"{s['mean_z2']:.2f}")


def _codes_text(res: dict[str, Any]) -> str:
    by_code: dict[str, list[str]] = {}
    for r in res["runs"]:
        cases = by_code.setdefault(r.get("code", res["code"]), [])
        if r["case"] not in cases:
            cases.append(r["case"])
    if len(by_code) == 1:
        return f"`{next(iter(by_code))}`"
    return "; ".join(f"`{c}` for {', '.join(cs)}" for c, cs in by_code.items())


def write_doc(res: dict[str, Any]) -> None:
    summ = res["summary"]
    n = max(d["runs"] for d in summ.values())
    L = ["# Physics the model lacks: what it does, and what remedies it", "",
         "Generated by `eval/unmodelled_physics.py` ("
         f"{n} seeded 180 s flights per case, seeds 0-{n - 1}, open-loop disturbance K = 1, "
         "filter `ekf` with the defaults). Each case adds one effect to the same flights. "
         "Final estimate, all 18 instrument errors: the number of (flight, error) pairs "
         "more than 3 sigma from the truth (about 0.5 per 10 flights if the sigmas are "
         "right), the largest error / sigma, and the mean of (error / sigma)^2 (1 if the "
         "sigmas are right; below 1 conservative).", "",
         "| case | without the remedy: > 3 sigma | largest | mean (e/sigma)^2 | remedy | "
         "with it: > 3 sigma | largest | mean (e/sigma)^2 | sigma with / without |",
         "|---|---|---|---|---|---|---|---|---|"]
    remedy = {"none": "none needed; the pair shows the cost of the default "
                      "`altitude_scale_sigma` = 0.05 against 0",
              "boom": "`air_data_position.*` = the sensor's position",
              "delays": "`delay.*` = the delays",
              "altitude +5%": "the default `altitude_scale_sigma` = 0.05 (without: 0)",
              "altitude -5%": "the default `altitude_scale_sigma` = 0.05 (without: 0)",
              "wind": "none (see below)", "earth rate": "none (see below)",
              "upwash 5%": "none: model error (see below)",
              "IMU misaligned 0.5 deg": "none: model error (see below)"}
    for case, (what, *_rest) in CASES.items():
        d = summ.get(case)
        if d is None:
            continue
        row = f"| {case}: {what} | {_cell(d['without'])} | {remedy[case]} | "
        if "with" in d:
            row += (f"{_cell(d['with'])} | {d['sigma_ratio_gm']:.2f} (largest "
                    f"`{d['sigma_ratio_max_name']}` {d['sigma_ratio_max']:.2f}) |")
        else:
            row += "| | | |"
        L.append(row)
    L += ["", "## Reading it", "",
          "- **Air-data boom.** The model's u, v, w are the velocity of the IMU's location; "
          "a boom sees omega x r more. Left uncorrected it is explained by wrong instrument "
          "errors with small sigmas. `air_data_position.*` (docs/guide/parameters.md) removes it "
          "before each update.",
          "- **Late sensors.** A delay of tens of ms turns into `bias_theta`, `bias_alpha` "
          "and scale-factor errors. `delay.*` takes each measurement forward to its stamp to "
          "first order.",
          "- **Pressure altitude.** The model integrates geometric height; pressure "
          "altitude's changes differ from it by the temperature's deviation from the "
          "standard atmosphere (3.5 % per 10 K). Without an allowance the filter bends "
          "`bias_V` and the scale factors to explain it, with no sign in the altitude NIS. "
          "The default `altitude_scale_sigma` = 0.05 lets `bias_h` walk in proportion to "
          "the climb rate. Its cost on flights without the error is the `none` row's last "
          "column; set it to 0 for geometric (GNSS) altitude.",
          "- **Wind.** A constant wind changes nothing in the body-axis kinematics of the "
          "air-relative velocity, which is what the air data measure and the model "
          "integrates (the altitude rate uses it too, so a vertical wind would be model "
          "error). No remedy is needed.",
          "- **Earth's rotation.** 7.3e-5 rad/s is small against the gyro biases and their "
          "sigmas; over a flight with turns its body-axis components change, which the "
          "constant `bias_p/q/r` cannot follow, but the effect is within the sigmas here.",
          "- **Upwash and sidewash** (a vane reading (1 + k) times the flow angle) is not in "
          "the contract's error model, which has biases only on alpha and beta. It is model "
          "error with no parameter to describe it: at 5 % it biases `bias_alpha`, `bias_V` "
          "and the gyro scale factors `scale_q` and `scale_r` by about 3 sigma on average. "
          "Calibrate the vanes (or estimate the upwash with a batch tool) before using them "
          "here, or read those errors with that in mind.",
          "- **IMU misalignment.** The estimator's body axes are the IMU's. If the IMU is "
          "pitched against the airframe axes of the vanes and the attitude reference, the "
          "offset shows up in `bias_alpha` and `bias_theta` (here about 0.006 rad of the "
          "0.0087): they are then the vane's and the attitude reference's offsets from the "
          "IMU's axes, which is what the corrected state needs, but not their errors "
          "against the airframe. The truth here is the airframe, hence the table.",
          "", "Not covered here, and model error on real data: position error of the static "
          "source, a flexible airframe, vane dynamics beyond a pure delay. The sigmas do not "
          "include them.", ""]
    DOC.write_text("\n".join(L))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--case", action="append", choices=list(CASES))
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args(argv)
    if args.report_only:
        write_doc(json.loads(RESULTS.read_text()))
        return 0
    cases = args.case or list(CASES)
    kept: list[dict[str, Any]] = []
    if args.case and RESULTS.is_file():  # rerun some cases: keep the others' runs
        old = json.loads(RESULTS.read_text())
        kept = [dict(r, code=r.get("code", old["code"])) for r in old["runs"]
                if r["case"] not in cases]
    jobs = [(c, s) for c in cases for s in range(args.runs)]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        runs = []
        for i, r in enumerate(pool.imap_unordered(one_run, jobs), 1):
            runs.append(r)
            print(f"\r{i}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s", end="",
                  file=sys.stderr, flush=True)
    print(file=sys.stderr)
    code = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip() or "unknown"
    for r in runs:
        r["code"] = code
    runs += kept
    codes = sorted({r["code"] for r in runs})
    res = {"code": ", ".join(codes), "runs": sorted(runs, key=lambda r: (r["case"], r["seed"])),
           "summary": summarize(runs)}
    RESULTS.write_text(json.dumps(res, indent=1) + "\n")
    write_doc(res)
    print(json.dumps(res["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
