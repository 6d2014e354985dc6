"""``--gains FILE``: a controller's parameters from a TOML or JSON file.

Either a flat map of the controller's parameters::

    hidden = 50          # TOML
    lr_w = 10.0

or one table per controller, so that one file serves ``of2 paper --controllers …``::

    [nn]
    hidden = 50
    [rise]
    alpha2 = 2.0

The values are validated against the controller's declared parameters
(:func:`of2.controllers.validate_params`) and end up, defaults filled in, in the
recording's metadata (``gains``).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from of2 import controllers

MAX_BYTES = 1 << 20


class GainsFileError(ValueError):
    """The gains file cannot be read or does not fit the controller; the message says how."""


def read(path: Path) -> dict[str, Any]:
    """The file's top-level map (TOML by default; JSON for ``.json``)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise GainsFileError(f"cannot read the gains file {path}: {exc.strerror or exc}") from None
    if len(raw) > MAX_BYTES:
        raise GainsFileError(f"the gains file {path} is larger than {MAX_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        kind = "JSON" if path.suffix.lower() == ".json" else "TOML (use a .json name for JSON)"
        raise GainsFileError(f"the gains file {path} is not valid {kind}: {exc}") from None
    if not isinstance(data, dict):
        raise GainsFileError(f"the gains file {path} must hold a map of parameter = value")
    return data


def for_controller(data: dict[str, Any], name: str, path: Path | str = "the gains file",
                   required: bool = True) -> dict[str, Any] | None:
    """The parameters of controller ``name`` in ``data`` (a table ``[name]`` or a flat map), validated.

    Returns the map as written (validated; defaults are filled in later, at the trial), or
    None when the file has per-controller tables but none for ``name`` and ``required`` is False.

    Raises:
        GainsFileError: no parameters for ``name``, or they do not validate.
    """
    registered = set(controllers.names())
    tables = {k for k, v in data.items() if isinstance(v, dict) and k in registered}
    if name in data and isinstance(data[name], dict):
        params = data[name]
    elif tables:
        if not required:
            return None
        raise GainsFileError(f"{path} has tables for {', '.join(sorted(tables))} but none for {name!r}; "
                             f"add [{name}]")
    else:
        params = data
    try:
        controllers.validate_params(controllers.load(name), params)
    except controllers.ControllerError as exc:
        raise GainsFileError(f"{path}: {exc}") from None
    return dict(params)
