"""The evaluation page's prose (eval/templates/evaluation.md) and eval/study.py's filling
of it: every fragment the script names exists and gets exactly the values it asks for (also
on the branches the cached results do not take), and a fragment renders the text the
script wrote before its prose moved to the template."""

from __future__ import annotations

import ast
import importlib.util
import string
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STUDY = ROOT / "eval" / "study.py"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("eval_study", STUDY)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _fill_calls() -> list[tuple[int, list[str], set[str]]]:
    """(line, fragment names it may use, keyword names) of every _text / _lines call."""
    calls = []
    for node in ast.walk(ast.parse(STUDY.read_text(encoding="utf-8"))):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in ("_text", "_lines")):
            assert node.args, f"line {node.lineno}: a fill without a fragment name"
            calls.append((node.lineno, _names_of(node.args[0]), {k.arg for k in node.keywords}))
    return calls


def _names_of(expr: ast.expr) -> list[str]:
    """The fragment names an argument can be: a constant, or either side of a conditional
    (a variable: none known here)."""
    if isinstance(expr, ast.Constant) and isinstance(expr.value, str):
        return [expr.value]
    if isinstance(expr, ast.IfExp):
        return _names_of(expr.body) + _names_of(expr.orelse)
    return []


def test_every_fill_names_a_fragment_and_gives_exactly_its_values(study):
    frags = study._fragments()
    calls = _fill_calls()
    assert len(calls) > 50
    for line, names, keywords in calls:
        for name in names:
            assert name in frags, f"line {line}: no fragment {name!r}"
            assert set(frags[name].get_identifiers()) == keywords, (line, name)
            assert frags[name].is_valid(), name


def test_every_fragment_is_used(study):
    src = STUDY.read_text(encoding="utf-8")
    constants = {c.value for c in ast.walk(ast.parse(src))
                 if isinstance(c, ast.Constant) and isinstance(c.value, str)}
    unused = [name for name in study._fragments() if name not in constants]
    assert not unused


def test_fragments_split_at_their_headings(tmp_path, study, monkeypatch):
    tpl = tmp_path / "t.md"
    tpl.write_text("comment\n<!-- fragment a -->\nx ${v}\n\n<!-- fragment b -->\n$$ ${w}\n",
                   encoding="utf-8")
    monkeypatch.setattr(study, "TEMPLATE", tpl)
    study._fragments.cache_clear()
    try:
        assert study._lines("a", v=1) == ["x 1", ""]  # a trailing blank line is kept
        assert study._text("b", w="y") == "$ y"
        with pytest.raises(KeyError):
            study._text("a")  # a value not given: refused, not left as "${v}"
    finally:
        study._fragments.cache_clear()


def test_case_section_renders_the_text_written_before(study):
    """The case section for given numbers, against the lines the script's f-strings wrote
    before the template (the same expressions, kept here)."""
    res = {"runs": 20, "duration_s": 180.0, "identifiable": ["bias_ax", "scale_q"],
           "weakly_identifiable": [], "not_identifiable": ["bias_h"], "elapsed_s": 611.4,
           "jobs": 2, "sim_s_mean": 7.93, "crb_s_mean": 2.06}
    case, jac, bg = "matched", "at the lagged reference (x)", "on (y)"
    tables = ["#### T", "", "| a |", ""]
    paths = {"rmse": "r.png", "anees": "a.png", "convergence": "c.png"}
    N = res["runs"]
    before = [f"## Case `{case}`: {N} runs × {res['duration_s']:g} s", ""]
    before += ["Measurement Jacobians " + jac + "; background relinearization of the start: "
               + bg + ".", ""]
    before += [f"Identifiable ({len(res['identifiable'])}): "
               + ", ".join(f"`{n}`" for n in res["identifiable"]) + ".  ",
               "Weakly identifiable: " + (", ".join(f"`{n}`" for n in res["weakly_identifiable"])
                                           or "none") + ".  ",
               "Not identifiable: " + (", ".join(f"`{n}`" for n in res["not_identifiable"])
                                        or "none") + ".", ""]
    before += tables
    before += [f"![RMSE/CRB]({paths['rmse']})", "", f"![ANEES]({paths['anees']})", "",
               f"![convergence]({paths['convergence']})", ""]
    before += [f"Study time: {res.get('elapsed_s'):.0f} s with {res.get('jobs', '?')} "
               f"processes (simulation {res['sim_s_mean']:.1f} s and CRB "
               f"{res['crb_s_mean']:.1f} s per flight).", ""]
    after = study._lines(
        "case", case=case, runs=N, duration=f"{res['duration_s']:g}", jacobian=jac,
        background=bg, n_identifiable=len(res["identifiable"]),
        identifiable=study._names(res["identifiable"]),
        weak=study._names(res["weakly_identifiable"]) or "none",
        not_identifiable=study._names(res["not_identifiable"]) or "none",
        tables=study._block(tables), rmse_png=paths["rmse"], anees_png=paths["anees"],
        convergence_png=paths["convergence"], elapsed=f"{res['elapsed_s']:.0f}",
        jobs=res["jobs"], sim_s=f"{res['sim_s_mean']:.1f}", crb_s=f"{res['crb_s_mean']:.1f}")
    assert after == before


def test_cost_line_renders_the_text_written_before(study):
    t = {"duration_s": 180.0, "runs": 5,
         "filters": {"joint_ud": {"median_s": 4.701, "us_per_step": 130.6},
                     "ekf": {"median_s": 1.482, "us_per_step": 41.2}}}
    before = ("- Cost (wall time of the sequencer + estimator loop per "
              f"{t['duration_s']:g} s flight, one process, median of {t['runs']} flights): "
              + ", ".join(f"`{f}` {t['filters'][f]['median_s']:.2f} s "
                          f"({t['filters'][f]['us_per_step']:.0f} µs per IMU step)"
                          for f in study.FILTERS if f in t["filters"]) + ".")
    assert study._cost_line(t) == before
    assert study._cost_line(None) == ("- Cost: see the per-case tables (measured under the "
                                      "study's load).")
    assert string.Template.delimiter == "$"  # the template's placeholders
