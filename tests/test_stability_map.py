"""OF²'s stability map: the lookup (of2/stability.py), the committed map's known answers, a
trial that reproduces two of its points, and the Baxter bridge's warning from it."""

from __future__ import annotations

import pytest

from of2 import stability
from of2tools.studies import stability as smap_tools
from of2tools.studies.sweep import run_job
from services.baxter_bridge.stability import of2_stability

MAP = stability.load_map()
needs_map = pytest.mark.skipif(MAP is None, reason="docs/data/stability-map.json not made yet")

TOY = {"axes": {"link_damping": [0.7, 3.0], "latency_s": [0.0, 0.005], "state_rate_hz": [100.0, 1000.0]},
       "points": [{"link_damping": b, "latency_s": t, "state_rate_hz": r,
                   "status": "stable" if (b == 3.0 or t == 0.0) else "limit_cycle", "error_norm": 1.0}
                  for b in (0.7, 3.0) for t in (0.0, 0.005) for r in (100.0, 1000.0)]}


def test_the_lookup_rounds_to_the_unsafe_side():
    # between grid points: the lower damping, the longer latency
    a = stability.assess(TOY, 2.9, 0.0001, 1000.0)
    assert a["at"] == {"link_damping": 0.7, "latency_s": 0.005, "state_rate_hz": 1000.0} and a["stable"] is False
    assert stability.assess(TOY, 3.0, 0.005, 1000.0)["stable"] is True
    assert stability.assess(TOY, 0.7, 0.0, 1000.0)["stable"] is True
    # a per-joint damping counts by its smallest joint
    assert stability.assess(TOY, [5.0] * 6 + [0.8], 0.004, 1000.0)["stable"] is False
    # the nearest rate on a log scale
    assert stability.assess(TOY, 3.0, 0.004, 250.0)["at"]["state_rate_hz"] == 100.0
    assert stability.assess(TOY, 3.0, 0.004, 500.0)["at"]["state_rate_hz"] == 1000.0


def test_outside_the_map_there_is_no_answer():
    for args in ((0.5, 0.001, 1000.0), (3.0, 0.009, 1000.0)):
        a = stability.assess(TOY, *args)
        assert a["stable"] is None and a["status"] == "outside" and "outside" in a["why"]
    with pytest.raises(ValueError, match="damping"):
        stability.assess(TOY, -1.0, 0.001, 1000.0)
    with pytest.raises(ValueError, match="latency"):
        stability.assess(TOY, 1.0, float("nan"), 1000.0)
    with pytest.raises(stability.StabilityMapError, match="axis"):
        stability.assess({"points": []}, 1.0, 0.001, 1000.0)


def test_the_bridge_warns_where_the_map_says_unstable():
    bad = of2_stability({"stability_map": TOY, "link_latency_s": 0.004}, None, 1000.0)
    assert bad["stable"] is False and "not stable" in bad["warning"] and "placeholder" in bad["warning"]
    good = of2_stability({"stability_map": TOY, "robot_params": {"link_damping": [3.0] * 7}}, 0.0004, 1000.0)
    assert good["stable"] is True and good["warning"] is None
    # the latency: the documented SDK path plus the bridge's own measurement of its loop
    assert good["latency_s"] == pytest.approx(stability.SDK_PATH_LATENCY_S + 0.0004)
    assert "measured" in good["latency_from"]
    none = of2_stability({}, None, 1000.0)
    assert none["stable"] is None and none["warning"] is None and none["status"] == "no map"
    with pytest.raises(ValueError, match="robot_params"):
        of2_stability({"stability_map": TOY, "robot_params": [1.0]}, None, 1000.0)


@needs_map
def test_the_committed_map_covers_its_grid_and_knows_a_stable_and_an_unstable_point():
    axes = MAP["axes"]
    assert len(MAP["points"]) == len(axes["link_damping"]) * len(axes["latency_s"]) * len(axes["state_rate_hz"])
    assert {p["status"] for p in MAP["points"]} <= set(stability.STATUSES)
    # the twin as shipped (URDF damping 0.7) at the documented SDK latency, 1 kHz: the wrist limit cycle
    unstable = stability.assess(MAP, 0.7, stability.SDK_PATH_LATENCY_S, 1000.0)
    assert unstable["stable"] is False and unstable["at"]["latency_s"] == 0.005
    # heavily damped links with a short loop: stable
    stable = stability.assess(MAP, 10.0, 0.001, 1000.0)
    assert stable["stable"] is True
    assert stable["error_norm"] < unstable["error_norm"]


@needs_map
@pytest.mark.parametrize("damping, latency", [(0.7, 0.005), (10.0, 0.001)])
def test_a_fresh_trial_reproduces_the_map_point(damping, latency):
    job = next(j for j in smap_tools.jobs()[0]
               if j.values == {"link_damping": damping, "latency_s": latency, "state_rate_hz": 1000.0})
    row = run_job(job)
    point = next(p for p in MAP["points"] if {k: p[k] for k in job.values} == job.values)
    got = smap_tools.classify(row)
    assert got["status"] == point["status"] and got["cycle_joints"] == point["cycle_joints"]
    assert got["error_norm"] == pytest.approx(point["error_norm"], rel=1e-9)


def test_the_report_section_draws_both_maps_and_reads_their_edges(tmp_path):
    from of2tools.report.build import stability_section

    k2 = {"axes": {"k2": [10.0, 30.0], "latency_s": [0.0, 0.005]}, "link_damping": 0.7, "state_rate_hz": 1000.0,
          "points": [{"k2": k, "latency_s": t, "status": "stable" if (k == 10.0 or t == 0.0) else "limit_cycle",
                      "error_norm": 2.0 + k} for k in (10.0, 30.0) for t in (0.0, 0.005)]}
    m = {**TOY, "k2_map": k2, "trial": smap_tools.BASE, "limit_cycle_rule": "a rule",
         "run": {"trials": 12, "failed": 0}}
    path = tmp_path / "map.json"
    path.write_text(__import__("json").dumps(m))
    md = "\n".join(stability_section(path, tmp_path))
    assert md.startswith("## OF²'s stability map")
    assert (tmp_path / "stability-map.png").stat().st_size > 1000 and (tmp_path / "stability-map-k2.png").exists()
    # at 5 ms only the damped links are stable; at 0 ms every damping is
    assert "| 1000 Hz | 5 ms | 3.0 |" in md and "| 1000 Hz | 0 ms | 0.7 |" in md
    assert "| 5 ms | 10 | 12.00 |" in md and "| 0 ms | 30 | 32.00 |" in md
