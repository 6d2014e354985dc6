"""The priors table (services/sim/priors.py) says what the code uses, and docs show the table."""

from __future__ import annotations

from pathlib import Path

import pytest

from of2.robot import ENCODER_RESOLUTION
from services.sim.actuator import SeaParams
from services.sim.effects import EffectParams
from services.sim.firmware import FirmwareOptions
from services.sim.priors import PRIORS, Prior, markdown_table, prior

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("field", ["spring_stiffness", "spring_damping", "motor_inertia", "motor_damping",
                                   "motor_friction", "torque_kp", "torque_kd"])
def test_sea_defaults_are_the_nominal_priors(field):
    assert getattr(SeaParams(), field) == prior(f"sea.{field}").nominal


def test_effect_and_firmware_defaults_are_the_nominal_priors():
    e, f = EffectParams(), FirmwareOptions()
    assert e.sea_hysteresis == prior("sea.hysteresis").nominal
    assert e.sea_hysteresis_stiffness == prior("sea.hysteresis_stiffness").nominal
    assert e.coulomb == prior("effects.coulomb").nominal
    assert e.stiction == prior("effects.stiction").nominal
    assert e.stribeck_velocity == prior("effects.stribeck_velocity").nominal
    assert e.link_damping == prior("effects.link_damping").nominal
    assert e.no_load_speed_ratio == prior("effects.no_load_speed_ratio").nominal
    assert not e.torque_speed_limit  # the prior is for when it is switched on
    assert e.s1_spring_share == prior("effects.s1_spring_share").nominal
    assert e.s1_spring_model_error == prior("effects.s1_spring_model_error").nominal
    assert f.velocity_filter_hz == prior("firmware.velocity_filter_hz").nominal
    assert float(ENCODER_RESOLUTION) == pytest.approx(prior("encoder.resolution").nominal, rel=1e-12)


def test_every_unpublished_prior_has_a_range_and_a_reason():
    for p in PRIORS:
        assert p.reason and len(p.reason) > 20
        if p.status == "unpublished":
            lo, hi = (v if isinstance(v, tuple) else (v,) for v in (p.low, p.high))
            assert any(h > l for l, h in zip(lo, hi)), p.name  # an unpublished number has room


def test_prior_refuses_a_nominal_outside_its_range():
    with pytest.raises(ValueError, match="must lie in"):
        Prior("x", "1", 2.0, 0.0, 1.0, "unpublished", "a reason long enough to count")
    with pytest.raises(ValueError, match="status"):
        Prior("x", "1", 0.5, 0.0, 1.0, "guess", "a reason long enough to count")


def test_design_doc_carries_the_rendered_table():
    doc = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    assert markdown_table() in doc, "re-render: python -m services.sim.priors > table, paste into docs/design.md"
