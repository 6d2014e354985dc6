"""Each sim switch is declared once: its term in of2/vocab.py, used by the sim's option
dataclass field; TrialSpec, the CLI, the sweeps' parameters, the paper's condition labels,
the sim's reset config and the sim itself follow from it (docs/architecture.md, "Adding a
sim switch")."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import click
import pytest
import typer
import typer.main
from typer.testing import CliRunner

from of2 import vocab
from of2tools.cli import app
from of2tools.commands import trial as trial_cmd
from of2tools.commands.options import TWIN_PANEL, switch_options
from of2tools.paper import analyze
from of2tools.run.inprocess import engine_sim_config
from of2tools.run.trial import TrialSpec, sim_config
from of2tools.studies import params
from services.sim.effects import EffectParams
from services.sim.firmware import FirmwareOptions

FIRMWARE = vocab.terms(FirmwareOptions)
EFFECTS = vocab.terms(EffectParams)
GROUP = {FirmwareOptions: "firmware", EffectParams: "effects"}  # the sim's reset config key of each


def declared(cls: type, trial_option: bool) -> dict[str, vocab.Term]:
    """The switches ``cls`` declares with ``vocab.switch``, read from its fields themselves."""
    return {f.name: f.metadata["vocab"] for f in dataclasses.fields(cls)
            if "vocab" in f.metadata and f.metadata["trial_option"] is trial_option}


# Every sim switch a trial carries as its own field, with the option dataclass it belongs to.
TRIAL_SWITCHES = {name: (cls, term) for cls in GROUP for name, term in declared(cls, True).items()}
# The switches a trial sets through its effects map only (vocab.switch(..., trial_option=False)).
EFFECTS_MAP_SWITCHES = declared(EffectParams, False)
TRACKING = typer.main.get_command(app).commands["trial"].commands["tracking"]


def moved(term: vocab.Term):
    """A valid value of ``term`` other than its default."""
    if isinstance(term, vocab.Flag):
        return not term.default
    if isinstance(term, vocab.Choice):
        return next(v for v in term.values if v != term.default)
    return term.hi if term.default != term.hi else term.lo


def cli_args(term: vocab.Term, value) -> list[str]:
    """The command line that sets ``term`` to ``value``."""
    flag = vocab.option_name(term)
    if isinstance(term, vocab.Flag):
        return [flag if value else "--no-" + flag[2:]]
    return [flag, str(value)]


def option(term: vocab.Term) -> click.Option:
    found = [p for p in TRACKING.params if vocab.option_name(term) in p.opts]
    assert len(found) == 1, f"`of2 trial tracking` has no option {vocab.option_name(term)} for {term.name}"
    return found[0]


def test_the_sim_dataclasses_declare_their_switches_through_vocab():
    assert set(FIRMWARE) == {"pid_velocity", "velocity_filter_hz", "limiter_feedforward", "velocity_limits",
                             "gravity_payload"}
    assert {"s1_spring", "s1_spring_share", "s1_spring_model_error", "torque_speed_limit"} <= set(EFFECTS)
    assert set(EFFECTS_MAP_SWITCHES) == {"s1_spring_share", "s1_spring_model_error", "torque_speed_limit"}
    for cls, found in ((FirmwareOptions, FIRMWARE), (EffectParams, EFFECTS)):
        defaults = cls()
        for name, term in found.items():
            assert getattr(defaults, name) == term.default, f"{cls.__name__}.{name}"


@pytest.mark.parametrize("name", sorted(TRIAL_SWITCHES))
def test_a_trial_spec_switch_is_the_sim_s_own_term(name):
    """TrialSpec carries each trial switch of the sim with the very term the sim declares: the
    same default, range and help, and a refusal of what the term refuses."""
    cls, sim_term = TRIAL_SWITCHES[name]
    assert vocab.terms(TrialSpec)[name] is sim_term
    field = next(f for f in dataclasses.fields(TrialSpec) if f.name == name)
    assert field.default == sim_term.default
    assert field.type == vocab.value_type(sim_term).__name__
    assert f"``{name}``: {sim_term.help}" in TrialSpec.__doc__  # the generated fields are listed for a reader
    assert TrialSpec.from_dict({name: moved(sim_term)}).to_dict()[name] == moved(sim_term)


@pytest.mark.parametrize("name", sorted(TRIAL_SWITCHES))
def test_a_switch_is_an_option_of_of2_trial_tracking_with_its_term(name):
    """The option's name, default, help, panel and bounds (or choices) are the term's."""
    _, term = TRIAL_SWITCHES[name]
    opt = option(term)
    assert opt.help == term.help
    assert getattr(opt, "rich_help_panel", None) == TWIN_PANEL
    default = opt.default.value if hasattr(opt.default, "value") else opt.default
    assert default == term.default
    if isinstance(term, vocab.Range):
        assert (opt.min, opt.max) == (term.lo, term.hi)
    if isinstance(term, vocab.Choice):
        assert tuple(v.value for v in opt.type_descriptor.annotation) == term.values
    if isinstance(term, vocab.Flag):
        assert opt.is_flag and bool(opt.secondary_opts) == term.default  # --no-x only where x is on by default
    out = CliRunner().invoke(app, ["trial", "tracking", "--help"], env={"COLUMNS": "200", "TERM": "dumb"}).output
    assert vocab.option_name(term) in out


@pytest.mark.parametrize("name", sorted(n for n, (_, t) in TRIAL_SWITCHES.items() if not isinstance(t, vocab.Flag)))
def test_the_cli_refuses_what_the_term_refuses_with_exit_2(name):
    _, term = TRIAL_SWITCHES[name]
    bad = "neither" if isinstance(term, vocab.Choice) else str(term.hi * 2 + 1)
    res = CliRunner().invoke(app, ["trial", "tracking", vocab.option_name(term), bad, "--spawn", "never"])
    assert res.exit_code == 2, res.output
    assert vocab.option_name(term) in res.output and bad in res.output


@pytest.mark.parametrize("name", sorted(TRIAL_SWITCHES))
def test_a_switch_set_on_the_command_line_reaches_the_trial_spec(monkeypatch, name):
    """`of2 trial tracking --<switch> value` builds the TrialSpec with it (the trial itself is
    not run: the services' side of a moved switch is the next test's)."""
    _, term = TRIAL_SWITCHES[name]
    ran = []

    class Done:
        problems: list = []

    def capture(specs, *args, **kwargs):
        ran.extend(specs)
        return [Done()]

    monkeypatch.setattr(trial_cmd, "run_cli_trials", capture)
    value = moved(term)
    res = CliRunner().invoke(app, ["trial", "tracking", *cli_args(term, value), "--spawn", "never"])
    assert res.exit_code == 0, res.output
    (spec,) = ran
    assert getattr(spec, name) == value
    assert dataclasses.replace(spec, **{name: term.default}) == TrialSpec(kind="tracking")


@pytest.mark.parametrize("name", sorted(TRIAL_SWITCHES))
def test_a_moved_switch_reaches_the_sim_and_only_then(name):
    cls, term = TRIAL_SWITCHES[name]
    group = GROUP[cls]
    assert group not in sim_config(TrialSpec())  # at its default a switch is left out
    value = moved(term)
    spec = TrialSpec(**{name: value})
    assert sim_config(spec)[group] == {name: value}
    assert getattr(getattr(engine_sim_config(spec), group), name) == value


@pytest.mark.parametrize("name", sorted(TRIAL_SWITCHES))
def test_a_switch_is_a_sweep_parameter_and_its_own_condition(name):
    """A sweep names it like any TrialSpec field; a moved switch is a condition of its own in
    the paper's analysis (it does not merge into the nominal twin's)."""
    _, term = TRIAL_SWITCHES[name]
    assert params.resolve(name) == params.Target(name, "spec", name)
    spec, sim = params.apply({"kind": "tracking"}, {name: moved(term)})
    assert getattr(spec, name) == moved(term) and sim == {}
    assert analyze.variant_label(TrialSpec().to_dict()) == ""
    assert analyze.variant_label(spec.to_dict()) != ""


@pytest.mark.parametrize("name", sorted(EFFECTS_MAP_SWITCHES))
def test_an_effects_map_switch_reaches_the_sim_through_the_map(name):
    term = EFFECTS_MAP_SWITCHES[name]
    assert name not in {f.name for f in dataclasses.fields(TrialSpec)}
    value = moved(term)
    spec = TrialSpec(effects={name: value})
    assert sim_config(spec)["effects"] == {name: value}
    assert getattr(engine_sim_config(spec).effects, name) == value
    if not isinstance(term, vocab.Flag):  # a sized effect is a sweep parameter; an on/off one goes in the base
        assert params.apply({}, {f"effects.{name}": value})[0].effects == {name: value}


@pytest.mark.parametrize("cls, found", [(FirmwareOptions, FIRMWARE), (EffectParams, EFFECTS)])
def test_the_sim_refuses_what_the_term_refuses(cls, found):
    for name, term in found.items():
        bad = "neither" if isinstance(term, vocab.Choice) else (1 if isinstance(term, vocab.Flag) else term.hi + 1.0)
        with pytest.raises(ValueError, match=f"{cls.__name__}.{name}"):
            cls(**{name: bad})
        with pytest.raises(ValueError, match=name):
            TrialSpec(**{name: bad}) if name in vocab.terms(TrialSpec) else term.check(bad)


# --- the worked example of docs/architecture.md, on a stand-in for the sim's dataclass ---------

TORQUE_FILTER = vocab.Range("torque_filter_hz", 1.0, 1000.0, 1000.0, "Hz",
                            "Cut-off of the firmware's low-pass on the torque command.")


@dataclass(frozen=True)
class StandInOptions:
    torque_filter_hz: float = vocab.switch(TORQUE_FILTER)  # the one edit


@dataclass(frozen=True)
@vocab.with_switches(StandInOptions, after="kind")
class StandInSpec:
    """A trial spec."""

    kind: str = "tracking"
    label: str = ""


def test_the_worked_example_one_field_is_a_spec_field_and_an_option():
    assert [f.name for f in dataclasses.fields(StandInSpec)] == ["kind", "torque_filter_hz", "label"]
    assert StandInSpec().torque_filter_hz == 1000.0
    assert vocab.terms(StandInSpec) == {"torque_filter_hz": TORQUE_FILTER}
    stand_in = typer.Typer()
    seen = []

    @stand_in.command()
    @switch_options(vocab.trial_terms(StandInOptions))
    def run(duration: float = 1.0, switches: dict | None = None) -> None:
        """Run."""
        seen.append(StandInSpec(**switches))

    runner = CliRunner()
    assert runner.invoke(stand_in, ["--torque-filter", "30"]).exit_code == 2  # not its option name
    assert runner.invoke(stand_in, ["--torque-filter-hz", "30", "--duration", "2"]).exit_code == 0
    assert seen == [StandInSpec(torque_filter_hz=30.0)]
    refused = runner.invoke(stand_in, ["--torque-filter-hz", "0.5"])
    assert refused.exit_code == 2 and "--torque-filter-hz" in refused.output
    out = runner.invoke(stand_in, ["--help"], env={"COLUMNS": "200", "TERM": "dumb"}).output
    assert TORQUE_FILTER.help in out and "1.0<=x<=1000.0" in out and "Twin and robot interface" in out


def test_a_switch_declared_twice_is_refused():
    with pytest.raises(TypeError, match="torque_filter_hz"):
        @vocab.with_switches(StandInOptions, after="kind")
        class Twice:
            kind: str = "tracking"
            torque_filter_hz: float = 3.0
