"""The report's experiment at library level: Tables 2-4, Figs 1-3, Table 1's analogue."""
import csv
import io
import subprocess
import sys

import numpy as np
import pytest

from ledyn_ros.analysis import paper
from ledyn_ros.dynamics import coriolis_error_pct, load_model, split_torques


def test_published_rows_are_the_reports_tables():
    rows = paper.published_rows()
    assert len(rows) == 3 * 2 * 6
    assert {(r["table"], r["load_kg"]) for r in rows} == {(2, 0.0), (3, 1.0), (4, 2.0)}
    r = next(r for r in rows if r["table"] == 2 and r["arm"] == "stanford" and r["v"] == 0.5)
    assert (r["E1"], r["E4"], r["E6"]) == (15.0, 60.8, 0.72)
    r = next(r for r in rows if r["table"] == 3 and r["arm"] == "puma560" and r["v"] == 2.5)
    assert (r["E4"], r["E6"]) == (2140.0, 44.4)
    from importlib import resources
    text = resources.files("ledyn_ros").joinpath("data/paper_tables.csv").read_text()
    assert "Zomaya" in text and "Research Report 345" in text          # attribution ships with it


def test_error_metric_is_the_reports():
    """Error = |(f2 − f1)/f2|·100 with f1 = f2 without the Coriolis/centripetal part (§4.2)."""
    model = load_model("puma560").with_payload(1.0, payload_model="paper")
    q, qd, qdd = paper.operating_state(model, 1.5)
    s = split_torques(model, q, qd, qdd)
    f2, f1 = s.total, s.without_coriolis()
    np.testing.assert_allclose(coriolis_error_pct(s), np.abs((f2 - f1) / f2) * 100, rtol=1e-13)


def test_error_metric_edge_cases():
    e = coriolis_error_pct(coriolis=np.array([0.0, 1.0, 2.0]), total=np.array([0.0, 0.0, -4.0]))
    assert e[0] == 0.0 and e[1] == np.inf and e[2] == pytest.approx(50.0)


def test_operating_points():
    model = load_model("stanford")
    q, qd, qdd = paper.operating_state(model, 2.5)
    assert np.all(q == 0.4) and np.all(qd == 2.5) and np.all(qdd == 2.5)


def test_rows_by_le_equal_rows_by_ne():
    ne = paper.compute_rows(method="ne")
    le = paper.compute_rows(method="le")
    assert len(ne) == 36
    for a, b in zip(ne, le):
        assert (a["table"], a["arm"], a["v"]) == (b["table"], b["arm"], b["v"])
        for i in range(1, 7):
            assert a[f"E{i}"] == pytest.approx(b[f"E{i}"], rel=1e-9)


def test_rows_equal_direct_core_computation():
    rows = paper.compute_rows(arms=("stanford",))
    for r in rows:
        model = load_model("stanford")
        if r["load_kg"]:
            model = model.with_payload(r["load_kg"], payload_model="paper")
        s = split_torques(model, *paper.operating_state(model, r["v"]))
        e = np.abs(s.coriolis / s.total) * 100
        np.testing.assert_allclose([r[f"E{i}"] for i in range(1, 7)], e, rtol=1e-12)


def test_eq18_makes_E6_independent_of_load():
    """Under eq. 18 the last joint's torque scales with (m6 + m_load) as a whole, so E6 cannot change
    with the load — yet the published E6 does (one of the report's inconsistencies)."""
    rows = paper.compute_rows()
    for arm in paper.ARMS:
        for v in paper.OPERATING_V:
            e6 = [r["E6"] for r in rows if r["arm"] == arm and r["v"] == v]
            assert len(e6) == 3 and max(e6) == pytest.approx(min(e6), rel=1e-9)
    pub = [r["E6"] for r in paper.published_rows() if r["arm"] == "stanford" and r["v"] == 0.5]
    assert len(set(pub)) == 3


def test_point_mass_at_hand_origin_leaves_E6_alone_but_a_cube_does_not():
    """The report's own load (a cube centred at the hand origin, on joint 6's axis) as a point mass
    adds nothing to joint 6's torque, so E6 cannot depend on it either; a cube with its rotational
    inertia (m s²/6 about each axis) does change joint 6's torque."""
    rows = paper.compute_rows(payload_model="rigid_body", arms=("stanford",))
    e6 = [r["E6"] for r in rows if r["v"] == 1.0]
    assert max(e6) == pytest.approx(min(e6), rel=1e-9)
    base = load_model("stanford")
    q, qd, qdd = paper.operating_state(base, 1.0)
    side = 0.08
    cube = base.with_payload(2.0, inertia=np.eye(3) * 2.0 * side ** 2 / 6)
    t6_cube, t6_bare = split_torques(cube, q, qd, qdd).total[5], split_torques(base, q, qd, qdd).total[5]
    assert abs(t6_cube - t6_bare) > 0.5 * abs(t6_bare)


def test_formats_and_csv_columns():
    rows = paper.compute_rows()
    text = paper.format_comparison(rows)
    assert "Table 2." in text and "Table 4." in text and "(15)" in text
    md = paper.format_comparison(rows, fmt="markdown")
    assert md.count("| v |") == 3
    parsed = list(csv.DictReader(io.StringIO(paper.rows_to_csv(rows))))
    assert list(parsed[0]) == paper.COLUMNS and len(parsed) == 36
    assert float(parsed[0]["E1"]) == rows[0]["E1"]                 # full precision


def test_figures_written(tmp_path):
    paths = paper.plot_figures(paper.compute_rows(), tmp_path)
    assert [p.name for p in paths] == ["fig1_case1.png", "fig2_case2.png", "fig3_case3.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_cli_csv_prints_computed_values_only():
    r = subprocess.run([sys.executable, "-m", "ledyn_ros.analysis.paper_cli", "--csv"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(io.StringIO(r.stdout)))
    assert len(rows) == 36 and list(rows[0]) == paper.COLUMNS
    ref = {(int(x["table"]), x["arm"], float(x["v"])): x for x in rows}
    for c in paper.compute_rows():
        assert float(ref[(c["table"], c["arm"], c["v"])]["E2"]) == pytest.approx(c["E2"], rel=1e-12)


def test_cli_text_markdown_figures_timing(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ledyn_ros.analysis.paper_cli", "--markdown", "--figures",
                        str(tmp_path), "--timing"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "**Table 3." in r.stdout and "Table 1." in r.stdout and "report 0.208 s" in r.stdout
    assert (tmp_path / "fig2_case2.png").exists()


def test_cli_bad_arm_is_a_clear_error():
    r = subprocess.run([sys.executable, "-m", "ledyn_ros.analysis.paper_cli", "--arms", "nosuch"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "unknown model 'nosuch'" in r.stderr


def test_table1_timing_cases():
    t = paper.table1_timing(repeats=50)
    assert set(t) == {"I", "II", "NE"} and all(v > 0 for v in t.values())
