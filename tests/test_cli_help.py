"""Every command's ``--help`` reads, and usage errors exit 2 in every command.

The CLI is walked from its click tree, so a command added later is checked too. Rules:
no type placeholder on flags (``<bool>``), arguments in the usage line as ``FILES...``
(not ``{files}...``), no sentence broken where the docstring's source line ended (the
help is rendered at two widths: a paragraph must wrap differently, never at the same
word), no validation-library wording, and a command with many options groups them into
panels.
"""

from __future__ import annotations

import re

import pytest
import typer.main
from typer.testing import CliRunner

from of2tools.cli import app

runner = CliRunner()
ROOT = typer.main.get_command(app)
LONG_OPTION_LIST = 14  # options above which a command's help must be grouped into panels


def _commands(group=ROOT, path=()):
    yield path, group
    for name, cmd in getattr(group, "commands", {}).items():
        yield from _commands(cmd, (*path, name))


COMMANDS = {" ".join(p) or "of2": (list(p), c) for p, c in _commands()}


def _help(path: list[str], width: int) -> str:
    res = runner.invoke(app, [*path, "--help"], env={"COLUMNS": str(width), "TERM": "dumb"})
    assert res.exit_code == 0, res.output
    return res.output


def _text_lines(out: str) -> list[str]:
    """The help's lines outside the option boxes, stripped."""
    return [ln.strip() for ln in out.splitlines() if ln.strip() and not ln.lstrip().startswith(("│", "╭", "╰"))]


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_help_reads(name):
    path, cmd = COMMANDS[name]
    out = _help(path, 100)
    assert "<bool>" not in out, f"`{name} --help` shows a <bool> placeholder:\n{out}"
    assert not re.search(r"\{[A-Za-z_.]+\}", out.split("\n\n")[0] + out), f"`{name} --help`: {{name}} placeholder:\n{out}"
    for bad in ("Value error", "Input should be"):
        assert bad not in out
    # A paragraph that wraps where the terminal ends: at another width its lines end elsewhere.
    # A line that ends exactly where the docstring's source line ended (the same words at 100
    # and at 140 columns, short of either width) was broken by the source, not by the terminal.
    wide = _help(path, 140)
    narrow_lines, wide_lines = _text_lines(out), set(_text_lines(wide))
    broken = [ln for ln in narrow_lines if ln in wide_lines and len(ln) > 60 and ln[-1] not in ".:;)`"
              and not ln.startswith(("Usage:", "of2 ", "-", "*"))]
    assert not broken, f"`{name} --help` breaks sentences mid-line regardless of width: {broken}"
    n_opts = sum(1 for p in cmd.params if p.param_type_name == "option")
    if n_opts > LONG_OPTION_LIST:
        panels = set(re.findall(r"╭─ (.+?) ─", out))
        assert len(panels) >= 3, f"`{name}` has {n_opts} options in {panels}: group them (rich_help_panel)"


LEAF = sorted(n for n, (_, c) in COMMANDS.items() if not hasattr(c, "commands"))


@pytest.mark.parametrize("name", LEAF)
def test_unknown_options_are_usage_errors(name):
    path, _ = COMMANDS[name]
    res = runner.invoke(app, [*path, "--no-such-option-anywhere"])
    assert res.exit_code == 2, f"`{name} --no-such-option-anywhere` exited {res.exit_code}:\n{res.output}"
    assert "no-such-option-anywhere" in res.output


@pytest.mark.parametrize("name", [n for n in LEAF
                                  if any(p.name == "duration" for p in COMMANDS[n][1].params)])
def test_bad_numbers_are_refused_in_our_words(name):
    path, _ = COMMANDS[name]
    for value, words in (("soon", "'soon' is not a number"), ("nan", "'nan' is not a number"),
                         ("-1", "too small")):
        res = runner.invoke(app, [*path, "--duration", value], env={"COLUMNS": "200"})
        assert res.exit_code == 2, res.output
        assert words in res.output and "Value error" not in res.output and "Input should" not in res.output, res.output


@pytest.mark.parametrize("command", [["sweep"], ["calibrate"]])
def test_a_bad_spec_file_is_a_usage_error(tmp_path, command):
    bad = tmp_path / "bad.toml"
    bad.write_text("[base]\nno_such_option = 1\n")
    res = runner.invoke(app, [*command, str(bad)])
    assert res.exit_code == 2, res.output
    assert "bad.toml" in res.output


def test_an_unknown_controller_name_is_a_usage_error():
    res = runner.invoke(app, ["controllers", "nosuch"])
    assert res.exit_code == 2 and "no controller named 'nosuch'" in res.output, res.output


def test_plot_usage_errors_exit_2(tmp_path):
    rec = tmp_path / "x.mcap"
    rec.write_bytes(b"")
    res = runner.invoke(app, ["plot", str(rec), "--out", str(tmp_path / "no-such-folder" / "f.png")])
    assert res.exit_code == 2, res.output


@pytest.mark.parametrize("command", [["replay"], ["export"], ["plot"], ["compare"]])
def test_a_file_that_is_not_mcap_is_named_in_our_words(tmp_path, command):
    bad = tmp_path / "notes.mcap"
    bad.write_text("[one, two]\n")
    res = runner.invoke(app, [*command, str(bad)], env={"COLUMNS": "200"})
    assert res.exit_code != 0
    assert "invalid magic" not in res.output and "(91, 111" not in res.output, res.output
    assert "not a readable MCAP file" in res.output and '"[one, two]"' in res.output, res.output
