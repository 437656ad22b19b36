"""Real data: the product on the two ATTAS maneuvers against the independent output-error fit.

The ATTAS CSVs (test/data/attas/) are imported with config/import/attas.yaml and replayed
with the installation (the noseboom 14.09 m ahead of the accelerometers; gravity 9.8):
each maneuver alone, both together (two bags), both in one bag 30 s apart, and without the
noseboom position. The reference is eval/attas_oem_reference.py's fit of the same data
(eval/results/attas_oem_reference.json, variant ``full_h_alpha``: the product's error set
with the pressure altitude's alpha error; its sigmas corrected for coloured residuals).

    .venv/bin/python eval/attas_compare.py

writes eval/results/attas_compare.json and docs/results/attas.md.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_state_estimator.core.names import ERROR_NAMES, G_STATIC  # noqa: E402
from flight_state_estimator.importer.cli import import_file  # noqa: E402
from flight_state_estimator.replay.pipeline import replay_bag  # noqa: E402

DATA = ROOT / "test" / "data" / "attas"
MAP = ROOT / "config" / "import" / "attas.yaml"
REFERENCE = ROOT / "eval" / "results" / "attas_oem_reference.json"
RESULTS = ROOT / "eval" / "results" / "attas_compare.json"
DOC = ROOT / "docs" / "results" / "attas.md"
INSTALLATION = {"gravity": 9.8, "air_data_position.x": 14.09, "air_data_position.y": 0.896,
                "air_data_position.z": 0.130}
DEG = 180 / math.pi
UNIT = {  # (unit, factor from SI) of each row; the scale factors are dimensionless
    **{f"bias_{k}": ("m/s^2", 1.0) for k in ("ax", "ay", "az")},
    **{f"bias_{k}": ("deg/s", DEG) for k in ("p", "q", "r")},
    **{f"scale_{k}": ("-", 1.0) for k in ("ax", "ay", "az", "p", "q", "r", "alpha", "beta")},
    "bias_V": ("m/s", 1.0),
    **{f"bias_{k}": ("deg", DEG) for k in ("alpha", "beta", "theta", "phi")},
}


def bags(d: Path) -> dict[str, Path]:
    """The imported bags: elv1, elv2, gap (both maneuvers in one bag, 30 s apart)."""
    out = {}
    for name in ("Elv1", "Elv2"):
        out[name.lower()] = d / name.lower()
        import_file(DATA / f"fAttas{name}.csv", MAP, out[name.lower()])
    rows: list[list[str]] = []
    header: list[str] = []
    for name, shift in (("Elv1", 0.0), ("Elv2", 30.0)):
        with (DATA / f"fAttas{name}.csv").open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader)
            rows += [[f"{float(r[0]) + shift:.2f}", *r[1:]] for r in reader]
    with (d / "gap.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    out["gap"] = d / "gap"
    import_file(d / "gap.csv", MAP, out["gap"])
    return out


def reference(maneuvers: list[str]) -> dict[str, tuple[float, float]] | None:
    data = json.loads(REFERENCE.read_text())
    for r in data["runs"]:
        if r["variant"] == "full_h_alpha" and r["maneuvers"] == maneuvers:
            return {k: (v["estimate"], v["sigma_coloured"]) for k, v in r["parameters"].items()}
    return None


def main() -> int:
    t0 = time.perf_counter()
    cases: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        b = bags(d)
        runs = {
            "elv1": ([b["elv1"]], INSTALLATION, ["elv1"]),
            "elv2": ([b["elv2"]], INSTALLATION, ["elv2"]),
            "both": ([b["elv1"], b["elv2"]], INSTALLATION, ["elv1", "elv2"]),
            "gap": ([b["gap"]], INSTALLATION, ["elv1", "elv2"]),
            "elv1, no noseboom position": ([b["elv1"]], {"gravity": 9.8}, None),
            "elv2, no noseboom position": ([b["elv2"]], {"gravity": 9.8}, None),
        }
        for name, (bag_list, params, ref_key) in runs.items():
            s = replay_bag(bag_list, d / ("out_" + name.replace(" ", "_").replace(",", "")),
                           params, report=False, write_bag=False)
            cases[name] = {"final": s["final"], "sigma": s["sigma"], "verdict": s["verdict"],
                           "reference": ref_key, "accounting": s["accounting"],
                           "noise": s["noise"], "rejected": s["rejected"]}
    meta = {"seconds": time.perf_counter() - t0}
    RESULTS.write_text(json.dumps({"meta": meta, "cases": cases}, indent=1))
    DOC.write_text(markdown(cases))
    print(DOC.read_text())
    return 0


def _row(name: str, s: dict, ref: dict | None) -> str:
    unit, k = UNIT.get(name, ("", 1.0))
    if name == "static_alpha":  # the reference's h_alpha (m/rad) = static_alpha V^2 / (2 g0)
        v2 = s["final"]["u"] ** 2 / (2 * G_STATIC)
        est, sig = s["final"][name] * v2, s["sigma"][name] * v2
        name, unit = "static_alpha V^2/(2 g0) (h_alpha)", "m/rad"
        r = ref.get("h_alpha") if ref else None
    else:
        est, sig = s["final"][name] * k, s["sigma"][name] * k
        r = ref.get(name) if ref else None
    if r is None:
        return f"| {name} | {unit} | {est:.4g} | {sig:.2g} | – | – | – |"
    rv, rs = r[0] * k if name in UNIT else r[0], r[1] * k if name in UNIT else r[1]
    if unit == "m/rad":
        rv, rs = r
    d = (est - rv) / math.hypot(sig, rs)
    flag = " **" if abs(d) > 3 else ""
    return f"| {name} | {unit} | {est:.4g} | {sig:.2g} | {rv:.4g} | {rs:.2g} | {d:+.1f}{flag} |"


def markdown(cases: dict[str, dict]) -> str:
    lines = [
        "# Real data: two ATTAS maneuvers (generated)",
        "",
        "Generated by `eval/attas_compare.py`; do not edit. The DLR ATTAS elevator maneuvers "
        "(25 Hz, 25 s each) imported with `config/import/attas.yaml` and replayed with the "
        "installation (`air_data_position` = (14.09, 0.896, 0.130) m FLU, `gravity` 9.8) and "
        "the default parameters. The reference is an independent output-error fit of the "
        "same data (`eval/attas_oem_reference.py`, variant `full_h_alpha`: the same "
        "instrument errors plus the pressure altitude's error with alpha; its sigmas "
        "corrected for coloured residuals, Morelli and Klein). Difference in combined sigma: "
        "(filter - fit) / sqrt(sigma_filter^2 + sigma_fit^2); ** beyond 3.",
        "",
    ]
    for name, s in cases.items():
        v = s["verdict"]
        lines += [f"## {name}", "",
                  f"Verdict **{v['status']}**" + (": " + "; ".join(
                      r for r, lv in zip(v["reasons"], v["levels"], strict=True)
                      if lv != "note") if v["status"] != "ok" else ""), ""]
        notes = [r for r, lv in zip(v["reasons"], v["levels"], strict=True) if lv == "note"]
        if notes:
            lines += ["Notes: " + "; ".join(notes), ""]
        rej = {t: a["dropped"] for t, a in s["accounting"].items() if a["dropped"]}
        lines += [f"Messages not used: {rej or 'none'}.", ""]
        ref = reference(s["reference"]) if s["reference"] else None
        lines += ["| error | unit | filter | sigma | fit | sigma (coloured) | diff / sigma |",
                  "|---|---|---|---|---|---|---|"]
        lines += [_row(n, s, ref) for n in ERROR_NAMES if n != "bias_h"]
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
