"""The closed-loop experiment: the pure metric/table/figure code, and one short real run (two sim
arms, two inverse_dynamics nodes, over rclpy on loopback)."""
import csv
import io

import numpy as np
import pytest

from ledyn_ros.analysis import tracking
from ledyn_ros.analysis.tracking import TrackingRun

NAMES = ["j1", "j2", "j3"]


def _run(terms, speed, payload, scale, rng):
    e = rng.normal(size=(400, 3)) * scale
    return TrackingRun("arm", payload, speed, terms, NAMES, e, peak_velocity=speed * 1.5)


def test_rms_and_max():
    e = np.array([[3.0, -1.0], [-4.0, 1.0]])
    assert np.allclose(tracking.rms_error(e), [np.sqrt(12.5), 1.0])
    assert np.allclose(tracking.max_error(e), [4.0, 1.0])
    for bad in (np.zeros((0, 2)), np.zeros(3), np.array([[np.nan, 1.0]])):
        with pytest.raises(ValueError):
            tracking.rms_error(bad)


def test_tables_csv_and_figure(tmp_path, rng):
    runs = []
    for payload in (0.0, 2.0):
        for speed in (1.0, 3.0):
            runs.append(_run("all", speed, payload, np.array([1e-4, 2e-4, 3e-4]) * speed, rng))
            runs.append(_run("no_coriolis", speed, payload, np.array([1e-3, 2e-3, 3e-3]) * speed, rng))
    rat = tracking.ratios(runs)
    assert len(rat) == 4 * 3 and all(8 < r["ratio"] < 12 for r in rat)
    md = tracking.table_markdown(runs)
    assert md.count("\n| arm |") == 8 + 4 and "no Coriolis/centripetal" in md and "| 2 | 3 |" in md
    txt = tracking.table_text(runs)
    assert txt.count("ratio") == 4
    rows = list(csv.DictReader(io.StringIO(tracking.table_csv(runs))))
    assert len(rows) == 8 * 3
    r0 = next(r for r in rows if r["terms"] == "all" and r["joint"] == "j2" and float(r["speed_scale"]) == 3.0
              and float(r["payload_kg"]) == 2.0)
    src = next(r for r in runs if r.terms == "all" and r.speed_scale == 3.0 and r.payload_kg == 2.0)
    assert float(r0["rms"]) == src.rms[1] and float(r0["max"]) == src.max[1]   # repr round-trips exactly
    paths = tracking.write_outputs(runs, tmp_path)
    png = paths["figure"].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    back = tracking.read_csv(paths["csv"])
    assert len(back) == 24 and back[0]["rms"] == float(rows[0]["rms"])


def test_figure_needs_both_feedforwards(tmp_path, rng):
    with pytest.raises(ValueError):
        tracking.figure([_run("all", 1.0, 0.0, 1e-3, rng)], tmp_path / "x.png")


def test_cli_refuses_bad_arguments_without_starting_anything(tmp_path, capsys):
    from ledyn_ros.experiments.closed_loop import main
    assert main(["--speeds", "-1", "--out", str(tmp_path)]) == 1
    assert "speeds" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


@pytest.mark.timeout(400)
def test_closed_loop_with_the_node_shows_the_coriolis_part_matters(tmp_path):
    """A fast trajectory with a 1 kg payload: the arm fed the node's full feed-forward tracks clearly
    better than the one fed f1 (no Coriolis/centripetal part)."""
    from ledyn_ros.experiments.closed_loop import Config, run_experiment
    cfg = Config(model="puma560", speeds=(2.5,), payloads=(1.0,), seconds=3.0, ramp=0.6, settle=0.3,
                 real_time_factor=0.5)
    runs, paths = run_experiment(cfg, tmp_path, log=print)
    assert {r.terms for r in runs} == {"all", "no_coriolis"} and len(runs) == 2
    full = next(r for r in runs if r.terms == "all")
    no_cor = next(r for r in runs if r.terms == "no_coriolis")
    print(tracking.table_text(runs))
    print("sims:", paths["sim_status"], "exit codes:", paths["exit_codes"])
    assert full.errors.shape[1] == 6 and full.errors.shape[0] > 100
    assert np.linalg.norm(no_cor.rms) > 1.5 * np.linalg.norm(full.rms)
    assert full.rms.max() < 0.05                       # rad: the full feed-forward really tracks
    for kind in ("text", "markdown", "csv", "figure"):
        assert paths[kind].exists() and paths[kind].stat().st_size > 0
    # every process it started is gone, and each exited on its own signal handling
    assert set(paths["exit_codes"]) == {"sim_all", "sim_no_coriolis", "id_all", "id_no_coriolis"}
    assert all(code == 0 for code in paths["exit_codes"].values()), paths["exit_codes"]


def test_feedforward_age_finds_the_reference_the_applied_values_came_from():
    from ledyn_ros.dynamics import load_model, split_torques
    from ledyn_ros.experiments.closed_loop import feedforward_age
    from ledyn_ros.sim.trajectory import SinusoidTrajectory
    model = load_model("puma560")
    tr = SinusoidTrajectory(model, speed_scale=2.0, ramp_time=0.0)
    refs = [(int(k * 4e6), *tr.sample(k * 4e-3)) for k in range(100)]
    samples = []
    for k, lag in ((50, 0), (60, 3), (70, 10)):                 # applied: the ff of reference k - lag
        _, q, qd, qdd = refs[k - lag]
        ff = split_torques(model, q, qd, qdd).without_coriolis()
        samples.append((refs[k][0], np.zeros(6), ff))
    samples.append((refs[80][0], np.zeros(6), np.full(6, 123.0)))   # matches nothing
    ages = feedforward_age(refs, samples, model, "no_coriolis")
    assert np.allclose(ages[:3], [0.0, 0.012, 0.040]) and np.isnan(ages[3])
    # the full feed-forward does not match f1 values: Coriolis is not zero on a moving arm
    assert np.all(np.isnan(feedforward_age(refs, samples[:3], model, "all")))
