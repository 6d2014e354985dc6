"""How every ``of2`` command presents its help and its usage errors.

Typer draws the help; these classes set the few things it leaves to its defaults:

* docstring paragraphs are reflowed (single line breaks inside a paragraph become spaces),
  so the terminal wraps the text at its own width instead of breaking sentences where the
  source code did; lines that start a list item or are indented keep their break;
* flags show no type placeholder (a flag takes no value: typer would print ``<bool>``);
* the usage line names arguments as ``FILES...`` / ``[NAME]`` rather than ``{files}...``;
* a value that does not convert is refused in our words (typer converts with pydantic,
  whose messages read "Value error, …" or "Input should be a valid number, …").

:func:`apply` gives these classes to every command and group of an app that has not
chosen its own; ``of2tools.cli`` applies it once, after every command is registered.
"""

from __future__ import annotations

import math
import re
from typing import Any

import typer
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption
from typer.models import DefaultPlaceholder

# A line that starts a list item, an example or an indented block keeps its line break.
_KEEPS_BREAK = re.compile(r"^(\s|[-*•] |\d+[.)] |\$ |of2 )")


def reflow(text: str | None) -> str | None:
    """Join the lines of each paragraph of ``text`` (paragraphs: separated by a blank line)."""
    if not text:
        return text
    paragraphs = []
    for para in text.split("\n\n"):
        lines = para.split("\n")
        out = [lines[0]]
        for line in lines[1:]:
            if _KEEPS_BREAK.match(line) or not line.strip():
                out.append("\n" + line)
            else:
                out.append(" " + line.strip())
        paragraphs.append("".join(out))
    return "\n\n".join(paragraphs)


def _usage_name(param: TyperArgument) -> str:
    name = param.metavar if param.metavar is not None else (param.name or "").upper()
    name = name if param.required else f"[{name}]"
    return name + ("..." if param.nargs != 1 else "")


def _number(value: Any) -> str:
    return repr(value) if isinstance(value, str) else f"{value}"


def _is_nan(value: Any) -> bool:
    try:
        return math.isnan(float(value))
    except (TypeError, ValueError):
        return False


def our_words(error: Any) -> str:
    """One pydantic ``ValidationError`` of a command-line value, said as a person would."""
    parts = []
    for e in error.errors():
        kind, got, ctx = e.get("type", ""), e.get("input"), e.get("ctx") or {}
        if kind in ("float_parsing", "float_type") or _is_nan(got):
            parts.append(f"{_number(got)} is not a number")
        elif kind in ("int_parsing", "int_type", "int_from_float"):
            parts.append(f"{_number(got)} is not a whole number")
        elif kind in ("bool_parsing", "bool_type"):
            parts.append(f"{_number(got)} is not true or false (use 1/0, yes/no, true/false)")
        elif kind in ("greater_than_equal", "greater_than"):
            parts.append(f"{_number(got)} is too small: it must be {'≥' if kind.endswith('equal') else '>'} "
                         f"{ctx.get('ge', ctx.get('gt'))}")
        elif kind in ("less_than_equal", "less_than"):
            parts.append(f"{_number(got)} is too large: it must be {'≤' if kind.endswith('equal') else '<'} "
                         f"{ctx.get('le', ctx.get('lt'))}")
        elif kind == "finite_number":
            parts.append(f"{_number(got)} is not a finite number")
        elif kind == "value_error" and ctx.get("error") is not None:
            parts.append(str(ctx["error"]))
        else:
            parts.append(re.sub(r"^(Value|Assertion) error, ", "", e.get("msg", str(error))))
    return "; ".join(parts)


def _in_our_words(exc: typer.BadParameter) -> None:
    cause = exc.__cause__
    if cause is not None and type(cause).__name__ == "ValidationError" and hasattr(cause, "errors"):
        exc.message = our_words(cause)


class _Rules:
    """What :class:`Command` and :class:`Group` share."""

    def _tidy(self) -> None:
        self.help = reflow(self.help)

    def get_params(self, ctx: typer.Context) -> list:
        params = super().get_params(ctx)  # type: ignore[misc]
        for p in params:  # ours, and those typer adds (--help, --install-completion)
            if isinstance(p, TyperOption) and p.is_flag and p.metavar is None:
                p.metavar = ""  # a flag takes no value: no type placeholder in the help
        return params

    def parse_args(self, ctx: typer.Context, args: list[str]) -> list[str]:
        try:
            return super().parse_args(ctx, args)  # type: ignore[misc]
        except typer.BadParameter as exc:
            _in_our_words(exc)
            raise


class Command(_Rules, TyperCommand):
    """A typer command with the presentation rules of this module."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._tidy()

    def collect_usage_pieces(self, ctx: typer.Context) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        return pieces + [_usage_name(p) for p in self.get_params(ctx) if isinstance(p, TyperArgument)]


class Group(_Rules, TyperGroup):
    """A typer group (``of2``, ``of2 trial``, …) with the presentation rules of this module."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._tidy()


def apply(app: typer.Typer) -> None:
    """Give :class:`Command` / :class:`Group` to every command and group of ``app`` (and its
    sub-apps) that has kept typer's own class."""
    if _default(app.info.cls, TyperGroup):
        app.info.cls = Group
    for info in app.registered_commands:
        if _default(info.cls, TyperCommand):
            info.cls = Command
    for group in app.registered_groups:
        if _default(group.cls, TyperGroup):
            group.cls = Group
        if group.typer_instance is not None:
            apply(group.typer_instance)


def _default(cls: Any, typer_cls: type) -> bool:
    return cls is None or cls is typer_cls or isinstance(cls, DefaultPlaceholder)
