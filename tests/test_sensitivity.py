"""The in-process runner gives the services' numbers exactly, so its sensitivities are theirs."""

from __future__ import annotations

import pytest

from of2tools.studies.sensitivity import one_at_a_time, run_inprocess
from of2tools.run.trial import TrialSpec, run_trial


@pytest.mark.integration
@pytest.mark.parametrize("controller", ["of2", "pid"])
@pytest.mark.parametrize("interface", ["ideal", "baxter-sdk"])
def test_inprocess_equals_the_services(stack, controller, interface):
    local, bus, _events, out = stack
    spec = TrialSpec(controller=controller, duration=0.3, interface=interface, payload_kg=1.0)
    res = run_trial(spec, bus, out_dir=out, service_check=lambda: None)
    assert res.problems == []
    mine = run_inprocess(spec)
    for key in ("error_norm", "torque_controller", "torque_total", "samples"):
        assert mine[key] == res.metrics[key], key
    assert mine["diagnostics"]["error_norm"] == res.metrics["diagnostics"]["error_norm"]


def test_one_at_a_time_reports_each_factor_and_the_largest():
    base = TrialSpec(controller="of2", duration=0.3)
    factors = {"stiff_wrists": ("wrist springs 750", {"wrist_stiffness": 750.0}),
               "nothing": ("the nominal value again", {"wrist_stiffness": 250.0})}
    r = one_at_a_time(base, factors)
    assert r["factors"]["nothing"]["d_error_norm"] == 0.0
    assert r["factors"]["stiff_wrists"]["d_error_norm"] != 0.0
    assert r["largest"] == "stiff_wrists"


def test_inprocess_refuses_what_it_does_not_cover():
    with pytest.raises(ValueError, match="lockstep tracking"):
        run_inprocess(TrialSpec(timing="realtime"))
