"""Readings of the literature parameters side by side, E6's independence of everything but the
kinematics, and the fit of every published column: facts of the data, asserted as such."""
import csv
import io

import numpy as np
import pytest

from ledyn_ros.analysis import column_fit, paper, paper_cli, paper_figures, variants
from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.dynamics.metric import coriolis_error_pct
from ledyn_ros.dynamics.model import inertial_from_pseudo

# cells within 10 % of the published value, of 108, under eq. 18 (recomputed by ledyn_paper_tables --variants)
COUNTS = {
    ("default", "stanford"): 0,
    ("default", "puma560"): 3,
    ("stanford_d6_tool", "stanford"): 21,
    ("stanford_com_div10", "stanford"): 1,
    ("stanford_d6_tool_com_div10", "stanford"): 23,
    ("stanford_report_J6", "stanford"): 2,
    ("stanford_d6_tool_report_J6", "stanford"): 21,
    ("puma560_report_J6", "puma560"): 3,
    ("puma560_1994", "puma560"): 1,
}


@pytest.fixture(scope="module")
def summary():
    return variants.summary()


def test_every_variant_count(summary):
    got = {(r["variant"], r["arm"]): r["cells_within_10pct"] for r in summary}
    assert got == COUNTS
    assert all(r["cells_total"] == 108 for r in summary)
    assert all(0 < r["median_ratio"] <= r["max_ratio"] for r in summary)


def test_the_tool_length_decides_and_mostly_in_E5():
    rows = paper.compute_rows(arms=["stanford"], models=variants.variant_models("stanford_d6_tool"))
    pub = {(r["table"], r["v"]): r for r in paper.published_rows() if r["arm"] == "stanford"}
    hits = [i for r in rows for i in range(1, 7)
            if abs(r[f"E{i}"] - pub[(r["table"], r["v"])][f"E{i}"]) <= 0.1 * pub[(r["table"], r["v"])][f"E{i}"]]
    assert len(hits) == 21 and hits.count(5) == 15


def test_default_variant_is_the_node_model():
    for arm in paper.ARMS:
        a, b = load_model(arm), variants.variant_models("default")[arm]
        q = np.linspace(0.1, 0.6, a.n)
        np.testing.assert_array_equal(split_torques(a, q, q, q).total, split_torques(b, q, q, q).total)


def test_an_overlay_changes_only_what_it_names():
    base, tool = load_model("stanford"), variants.variant_models("stanford_d6_tool")["stanford"]
    for la, lb in zip(base.links, tool.links):
        np.testing.assert_array_equal(la.com, lb.com)
        np.testing.assert_array_equal(la.inertia, lb.inertia)
        assert la.mass == lb.mass
    for ja, jb in zip(base.joints[:-1], tool.joints[:-1]):
        np.testing.assert_array_equal(ja.pre, jb.pre)
    assert not np.array_equal(base.joints[-1].pre, tool.joints[-1].pre) or \
        not np.array_equal(base.joints[-1].post, tool.joints[-1].post)


@pytest.mark.parametrize("name, mass, printed", [
    ("stanford_report_J6", 0.51, [[0.00059, 0, 0, 0], [0, 0.00059, 0, 0], [0, 0, 0.0516, 0.1554], [0, 0, 0.1554, 1]]),
    ("puma560_report_J6", 0.09, [[0.000444, 0, 0, 0], [0, 0.000444, 0, 0], [0, 0, 0.0029, 0.032], [0, 0, 0.032, 1]]),
])
def test_report_J6_overlays_follow_from_the_printed_pseudo_inertia(name, mass, printed):
    model = next(iter(variants.variant_models(name).values()))
    m, com, inertia = inertial_from_pseudo(mass * np.array(printed))
    assert m == pytest.approx(mass)
    np.testing.assert_allclose(model.links[-1].com, com, atol=1e-12)
    np.testing.assert_allclose(model.links[-1].inertia, inertia, rtol=1e-9, atol=1e-15)


def test_bad_variants_are_named_not_crashes():
    good = "variants:\n  - {name: a, arms: [stanford], source: s}\n"
    cases = {
        "variants:\n  - {name: b, arms: [stanford]}\n": "source",
        good + "  - {name: b, arms: [stanford], source: s, extends: [zz]}\n": "'zz' is not a variant",
        good + "  - {name: a, arms: [stanford], source: s}\n": "defined twice",
        "variants:\n  - {name: b, arms: [stanford], source: s, colour: red}\n": "unknown field",
        "variants: 3\n": "a list under 'variants'",
    }
    for text, words in cases.items():
        with pytest.raises(variants.VariantError, match=words):
            variants.load_variants(text)
    bad_joint = variants.load_variants("variants:\n  - {name: b, arms: [stanford], source: s, "
                                       "overlay: {joint_9: {d: 1.0}}}\n")
    with pytest.raises(variants.VariantError, match="variant 'b'.*no joint 'joint_9'"):
        variants.variant_models("b", bad_joint)
    bad_value = variants.load_variants("variants:\n  - {name: b, arms: [stanford], source: s, "
                                       "overlay: {joint_6: {link: {mass: -1.0}}}}\n")
    with pytest.raises(Exception, match="variant b.*link_6|link_6.*mass") as ei:
        variants.variant_models("b", bad_value)
    assert "nan" not in str(ei.value).lower()


# ---- E6 is fixed by the kinematics alone --------------------------------------------------------

def _e6(model, load=None):
    rows = []
    for v in paper.OPERATING_V:
        m = model if load is None else load(model)
        s = split_torques(m, *paper.operating_state(m, v))
        rows.append((coriolis_error_pct(s)[5], s.total[5]))
    return np.array(rows)


def _with_link6(arm, **link):
    text = (f"variants:\n  - name: x\n    arms: [{arm}]\n    source: test\n"
            f"    overlay: {{joint_6: {{link: {link!r}}}}}\n").replace("'", "")
    return variants.variant_models("x", variants.load_variants(text))[arm]


@pytest.mark.parametrize("arm", paper.ARMS)
def test_E6_does_not_change_with_link6_inertia_mass_or_a_centred_payload(arm):
    base = load_model(arm)
    ref = _e6(base)
    I6 = base.links[-1].inertia
    others = {
        "inertia": _e6(_with_link6(arm, inertia=[float(I6[0, 0]) * 7.0, float(I6[0, 0]) * 7.0,
                                                  float(I6[2, 2]) * 0.2])),
        "centred cube, 1 kg, 0.1 m": _e6(base, lambda m: m.with_payload(
            1.0, com=(0.0, 0.0, 0.0), inertia=np.eye(3) * (1.0 * 0.1 ** 2 / 6), payload_model="rigid_body")),
        "eq. 18, 2 kg": _e6(base, lambda m: m.with_payload(2.0, payload_model="paper")),
    }
    for what, e in others.items():
        np.testing.assert_allclose(e[:, 0], ref[:, 0], rtol=1e-9, err_msg=what)
        assert np.all(np.abs(e[:, 1] - ref[:, 1]) > 1e-3 * np.abs(ref[:, 1])), what   # the torque did change
    # mass and a COM on the axis do not even reach joint 6's torque: only Izz does
    moved = _e6(_with_link6(arm, mass=3.0, com=[0.0, 0.0, 0.4]))
    np.testing.assert_allclose(moved, ref, rtol=1e-9, atol=1e-15)
    # the same check sees a body that is not symmetric about the axis
    off_axis = _e6(_with_link6(arm, com=[0.05, 0.0, 0.1]))
    assert np.max(np.abs(off_axis[:, 0] / ref[:, 0] - 1)) > 1e-3


# ---- the published columns against the form of an exact one -------------------------------------

def test_fit_recovers_a_known_column():
    v = np.array(paper.OPERATING_V)
    for d, g in ((-2.0, 3.0), (4.0, 0.0), (-5.0, 6.2)):
        e = 100 * v ** 2 / np.abs(d * v + v ** 2 + g)
        f = column_fit.fit_column(v, e)
        assert f.rms < 1e-10 and f.d == pytest.approx(d, rel=1e-8) and f.g == pytest.approx(g, abs=1e-8)
    with pytest.raises(ValueError):
        column_fit.fit_column(v, np.zeros(6))


def test_every_computed_column_has_the_form_exactly():
    fits = column_fit.fit_table_columns(paper.compute_rows())
    assert len(fits) == 36 and max(f.rms for f in fits.values()) < 1e-9


def test_every_published_column_fits_the_form():
    fits = column_fit.fit_table_columns(paper.published_rows())
    rms = np.array([f.rms for f in fits.values()])
    assert len(rms) == 36
    assert np.sqrt(np.mean(rms ** 2)) < 0.008                           # 0.77 % over all 36
    worst = max(fits, key=lambda k: fits[k].rms)
    assert worst == (3, "puma560", 6) and 0.035 < fits[worst].rms < 0.045   # 3.9 %
    for table in paper.LOADS_BY_TABLE:                                  # what the fits say of gravity
        assert fits[(table, "puma560", 2)].gravity_share(0.5) < 0.01    # PUMA E2: essentially none
        for arm in paper.ARMS:
            assert fits[(table, arm, 1)].gravity_share(0.5) < 0.02      # E1: none (vertical axis)
        assert fits[(table, "stanford", 2)].gravity_share(0.5) > 0.5    # Stanford E2: mostly gravity


def test_growing_columns():
    assert column_fit.growing_columns(paper.compute_rows()) == {"stanford": 10, "puma560": 14}
    assert column_fit.growing_columns(paper.published_rows()) == {"stanford": 15, "puma560": 14}


# ---- the command line and the figures ------------------------------------------------------------

def test_cli_variants_csv(capsys, summary):
    assert paper_cli.main(["--variants", "--csv"]) == 0
    out = capsys.readouterr().out
    rows = list(csv.DictReader(io.StringIO(out)))
    assert out.splitlines()[0] == "variant,arm,cells_within_10pct,cells_total,median_ratio,max_ratio"
    assert {(r["variant"], r["arm"]): int(r["cells_within_10pct"]) for r in rows} == COUNTS
    assert paper_cli.main(["--variants"]) == 0
    text = capsys.readouterr().out
    assert "stanford_d6_tool" in text and "0.263 m tool length" in text and "21/108" in text


def test_cli_one_variant(capsys):
    assert paper_cli.main(["--variant", "stanford_d6_tool", "--csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == 18 and {r["arm"] for r in rows} == {"stanford"}
    assert paper_cli.main(["--variant", "stanford_d6_tool"]) == 0
    assert "Stanford 21/108" in capsys.readouterr().out
    assert paper_cli.main(["--variant", "no_such"]) == 2
    err = capsys.readouterr().err
    assert "unknown variant 'no_such'" in err and "stanford_d6_tool" in err


def test_com_sweep_and_figures(tmp_path):
    assert variants.com_sweep([0.05, 0.1554, 0.418, 0.5]) == [20, 0, 21, 25]
    sweep = paper_figures.plot_com_sweep(tmp_path, distances=(0.05, 0.2, 0.418))
    fits = paper_figures.plot_column_fits(tmp_path)
    for p in [sweep, *fits]:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    assert sorted(p.name for p in fits) == ["fig_column_fit_puma560.png", "fig_column_fit_stanford.png"]


def test_the_comparison_doc_shows_the_variant_table_as_computed(summary):
    from pathlib import Path
    doc = (Path(__file__).resolve().parents[1] / "doc" / "paper_comparison.md").read_text()
    table = variants.format_summary(summary, fmt="markdown").split("\n\n")[0]
    assert table in doc
