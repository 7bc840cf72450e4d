"""ledyn_live's payload plots in-process (``viz.payload_plots``): statuses in, the .rrd read back.
The live loop that feeds them is test_live.py's
``test_live_pick_up_the_rerun_plots_show_the_estimate_converging_and_the_tracking_error``."""
from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from ledyn_ros.viz.payload_plots import COM_MIN_MASS_KG, PayloadPlots, plots_target
from ledyn_ros.viz.rerun_columns import RerunSinkError
from rerun_support import blueprint_views, read_scalars

T0 = 1_765_000_000_000_000_000


def _estimator(mass, com="0.0 0.0 0.05", state="holding", **kw):
    return {"estimate_mass_kg": repr(mass), "estimate_com_m": com, "sigma_mass_kg": "0.001",
            "sigma_com_m": "0.0005", "state": state, "published_mass_kg": "(none)", "residual_rms_nm": "0.3", **kw}


def _sim(sim_t, wall_t, mass, samples="250"):
    return {"sim_time_s": f"{sim_t:.3f}", "wall_time_s": f"{wall_t:.3f}", "payload_kg": str(mass),
            "payload_com_m": "0.0 0.0 0.05" if mass else "0.0 0.0 0.0", "tracking_error_rms_rad": "1.000e-03",
            "tracking_error_max_rad": "4.000e-03", "tracking_error_samples": samples}


def test_the_target_is_beside_the_nodes_file_or_its_viewer():
    assert plots_target("save:out/pickup.rrd") == "save:out/pickup.payload.rrd"
    assert plots_target("spawn") == "connect"                 # the viewer the node spawned
    assert plots_target("connect:9877") == "connect:9877"
    with pytest.raises(RerunSinkError, match="target"):
        plots_target("save:out/pickup.txt")


def test_statuses_become_series_on_the_loops_clock(tmp_path):
    path = tmp_path / "p.payload.rrd"
    plots = PayloadPlots(f"save:{path}")
    start = T0 + 3_000_000_000                      # the sim's loop started 3 s after T0 (wall)
    for i in range(8):
        sim_t = 0.25 * i
        plots.take("estimator", start + round(sim_t * 1e9), _estimator(0.0 if i < 4 else 2.0 - 0.1 / i,
                                                                       state="idle" if i < 4 else "holding"))
        # the sim's header is its wall clock, running ahead of sim time (real-time factor 0.5)
        plots.take("sim", start + round(2 * sim_t * 1e9), _sim(sim_t, 2 * sim_t, 0.0 if i < 3 else 2.0))
        plots.take("node", start + round(sim_t * 1e9), {"payload_mass_kg": "0.0", "payload_com_m": "0.0 0.0 0.0"})
    plots.close()
    plots.close()                                   # idempotent
    plots.take("node", start, {"payload_mass_kg": "1.0"})       # after close: nothing, no error
    assert plots.error is None and plots.counts["sim"] == 8
    data = read_scalars(path)
    t_sim, m_sim = data["/payload/mass/sim"]
    t_est, m_est = data["/payload/mass/estimate"]
    np.testing.assert_array_equal(t_sim, t_est)      # start + sim time, not the sim's wall clock
    assert list(m_sim) == [0.0] * 3 + [2.0] * 5
    assert m_est[-1] == pytest.approx(2.0 - 0.1 / 7)
    # the estimate's COM only while it has a mass (before: NaN, a gap in the line); the sim's always
    com = data["/payload/com/z/estimate"][1]
    assert np.isnan(com[:4]).all() and list(com[4:]) == [0.05] * 4
    assert list(data["/payload/com/z/sim"][1]) == [0.0] * 3 + [0.05] * 5
    assert list(data["/payload/state"][1]) == [1.0] * 4 + [2.0] * 4
    assert "/payload/mass/published" not in data     # nothing published yet
    assert list(data["/tracking_error/max"][1]) == [4e-3] * 8
    views = blueprint_views(path)
    assert ("TimeSeries", "payload/mass", "payload mass, kg: the estimate, what the estimator published, "
            "the sim, the node") in views
    assert ("TimeSeries", "tracking_error", "tracking error q_ref − q, rad: RMS and max over each sim period "
            "(0–0.5 rad shown; zoom out for more)") in views


def test_values_that_are_no_numbers_leave_gaps_and_are_counted(tmp_path):
    path = tmp_path / "bad.payload.rrd"
    plots = PayloadPlots(f"save:{path}")
    plots.take("estimator", T0, _estimator(math.nan, com="1 2", state="??", sigma_mass_kg="inf"))
    plots.take("sim", T0, {"payload_kg": "2.0"})                       # no times: left out
    plots.take("sim", T0, _sim(1.0, 1.0, 2.0, samples="0"))           # a period without states
    plots.take("node", T0, {"payload_mass_kg": "x", "payload_com_m": None})
    plots.take("estimator", T0 + 1, _estimator(1.5))
    plots.close()
    assert plots.counts["unreadable"] >= 7 and plots.error is None
    data = read_scalars(path)
    assert list(data["/payload/mass/estimate"][1]) == [1.5]
    assert "/tracking_error/rms" not in data and list(data["/payload/mass/sim"][1]) == [2.0]
    assert np.all(np.isfinite(np.concatenate([v for k, (_, v) in data.items() if "com" not in k.split("/")])))
    assert np.isnan(data["/payload/com/x/estimate"][1][0])         # the NaN mass's COM: a gap


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_viewer_target_opens_with_the_nodes_first_status_and_a_missing_one_is_said():
    plots = PayloadPlots(f"connect:{_free_port()}")    # nothing listens there
    plots.take("sim", T0, _sim(1.0, 1.0, 0.0))
    plots.take("estimator", T0, _estimator(0.0))
    assert not plots.opened and plots.error is None      # not tried before the node's status
    plots.take("node", T0, {"payload_mass_kg": "0.0", "payload_com_m": "0.0 0.0 0.0"})
    assert not plots.opened and "no Rerun viewer listens" in plots.error
    plots.take("node", T0, {"payload_mass_kg": "0.0"})   # off from then on, no exception
    plots.close()
    assert COM_MIN_MASS_KG == 0.05
