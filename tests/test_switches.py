"""Each sim switch is declared once: its term in of2/vocab.py, used by the sim's option
dataclass field; TrialSpec, the sim's reset config and the sim itself follow from it."""

from __future__ import annotations

import dataclasses

import pytest

from of2 import vocab
from of2tools.run.inprocess import engine_sim_config
from of2tools.run.trial import TRIAL_EFFECT_SWITCHES, TrialSpec, sim_config
from services.sim.effects import EffectParams
from services.sim.firmware import FirmwareOptions

FIRMWARE = vocab.terms(FirmwareOptions)
EFFECTS = vocab.terms(EffectParams)


def moved(term: vocab.Term):
    """A valid value of ``term`` other than its default."""
    if isinstance(term, vocab.Flag):
        return not term.default
    if isinstance(term, vocab.Choice):
        return next(v for v in term.values if v != term.default)
    return term.hi if term.default != term.hi else term.lo


def test_the_sim_dataclasses_declare_their_switches_through_vocab():
    assert set(FIRMWARE) == {"pid_velocity", "velocity_filter_hz", "limiter_feedforward", "velocity_limits",
                             "gravity_payload"}
    assert {"s1_spring", "s1_spring_share", "s1_spring_model_error", "torque_speed_limit"} <= set(EFFECTS)
    for cls, declared in ((FirmwareOptions, FIRMWARE), (EffectParams, EFFECTS)):
        defaults = cls()
        for name, term in declared.items():
            assert getattr(defaults, name) == term.default, f"{cls.__name__}.{name}"


@pytest.mark.parametrize("name", sorted(FIRMWARE) + list(TRIAL_EFFECT_SWITCHES))
def test_a_trial_spec_switch_is_the_sim_s_own_term(name):
    """TrialSpec carries the firmware's switches (and the effects it names) with the very term the
    sim declares: the same default, range and help."""
    spec_terms = vocab.terms(TrialSpec)
    sim_term = FIRMWARE.get(name) or EFFECTS[name]
    assert spec_terms[name] is sim_term
    field = next(f for f in dataclasses.fields(TrialSpec) if f.name == name)
    assert field.default == sim_term.default


@pytest.mark.parametrize("name", sorted(FIRMWARE) + list(TRIAL_EFFECT_SWITCHES))
def test_a_moved_switch_reaches_the_sim_and_only_then(name):
    term = FIRMWARE.get(name) or EFFECTS[name]
    group = "firmware" if name in FIRMWARE else "effects"
    assert group not in sim_config(TrialSpec())  # at its default a switch is left out
    value = moved(term)
    spec = TrialSpec(**{name: value})
    assert sim_config(spec)[group] == {name: value}
    assert getattr(getattr(engine_sim_config(spec), group), name) == value


@pytest.mark.parametrize("cls, declared", [(FirmwareOptions, FIRMWARE), (EffectParams, EFFECTS)])
def test_the_sim_refuses_what_the_term_refuses(cls, declared):
    for name, term in declared.items():
        bad = "neither" if isinstance(term, vocab.Choice) else (1 if isinstance(term, vocab.Flag) else term.hi + 1.0)
        with pytest.raises(ValueError, match=f"{cls.__name__}.{name}"):
            cls(**{name: bad})
        with pytest.raises(ValueError, match=name):
            TrialSpec(**{name: bad}) if name in vocab.terms(TrialSpec) else term.check(bad)
