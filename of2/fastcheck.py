"""Fast, complete validation of the high-rate stream messages.

The bus carries a JointState and a JointCommand every millisecond (plus a
Reference and a ControllerTelemetry that the recorder validates). Checking them
with the generic compiled validator and then walking them again for
finiteness costs about 30 µs a message on a 2-core machine; :func:`compile_checker`
turns a message's JSON Schema into one pass of small closures that checks the
schema *and* finiteness together in about a fifth of that.

It understands only the keywords our stream schemas use (``type`` object /
array / integer / number / string / boolean / null, ``properties``,
``required``, ``additionalProperties: false``, ``items``, ``minItems``,
``maxItems``, ``minimum``, ``maximum``, ``maxLength``, ``enum`` of scalars,
``oneOf``) and refuses any other schema with :class:`Unsupported`, so a schema
edit can never be half-checked: :mod:`of2.codec` then falls back to the generic
validator.

Semantics are JSON Schema draft 7 as implemented by the ``jsonschema``
package, plus "every float is finite" (of2.codec's rule); ``tests/test_fastcheck.py``
checks with Hypothesis that a checker accepts exactly the messages that
``jsonschema`` accepts and that are finite, over generated valid, mutated and
arbitrary msgpack values. The domain is what msgpack and JSON decode to
(dict, list, str, bytes, int, float, bool, None, msgpack ``ExtType``/``Timestamp``);
a value of any other Python type makes the checker raise :class:`Unsure` so
that the caller can use the generic validator instead.

Draft-7 details that matter here: an integral float (``3.0``) is an
``integer``; ``bool`` is neither ``integer`` nor ``number``; ``enum`` compares
numbers by value (``3.0`` matches ``3``) but never matches a bool to a number.
"""

from __future__ import annotations

from typing import Any, Callable

__all__ = ["Reject", "Unsupported", "Unsure", "compile_checker"]

Checker = Callable[[Any], None]

_SUPPORTED = {"type", "properties", "required", "additionalProperties", "items", "minItems", "maxItems",
              "minimum", "maximum", "maxLength", "enum", "oneOf",
              # annotations only
              "description", "title", "$schema", "$id", "default", "examples"}


class Reject(ValueError):
    """The message is invalid; ``str()`` says where and why."""


class Unsupported(ValueError):
    """The schema uses a keyword this module does not implement."""


class Unsure(TypeError):
    """A value of a Python type outside the msgpack/JSON domain: use the generic validator."""


# Types msgpack and JSON decoding can produce (besides ExtType/Timestamp, which no
# schema keyword accepts and which are therefore always rejected where they appear).
try:  # pragma: no branch
    import msgpack as _msgpack

    _EXT_TYPES: tuple[type, ...] = (_msgpack.ExtType, _msgpack.Timestamp)
except Exception:  # pragma: no cover - msgpack is a dependency
    _EXT_TYPES = ()
_PLAIN = (type(None), bool, int, float, str, bytes, list, dict) + _EXT_TYPES


def _other(x: Any) -> None:
    """Called for a value whose type a check did not expect: reject it if it is
    a plain wire type, otherwise say that this module cannot judge it."""
    if type(x) not in _PLAIN:
        raise Unsure(type(x).__name__)


def _describe(path: str) -> str:
    return path or "message"


def compile_checker(schema: dict, path: str = "") -> Checker:
    """A function that returns None for a valid, all-finite value and raises
    :class:`Reject` otherwise (:class:`Unsure` outside the wire domain).

    Raises:
        Unsupported: the schema uses a keyword this module does not implement.
    """
    unknown = set(schema) - _SUPPORTED
    if unknown:
        raise Unsupported(f"{_describe(path)}: unsupported schema keyword(s) {sorted(unknown)}")
    if "oneOf" in schema:
        if set(schema) - {"oneOf", "description", "title"}:
            raise Unsupported(f"{_describe(path)}: oneOf beside other keywords")
        return _one_of([compile_checker(s, path) for s in schema["oneOf"]], path)
    kind = schema.get("type")
    if kind == "object":
        return _object(schema, path)
    if kind == "array":
        return _array(schema, path)
    if kind in ("integer", "number"):
        return _number(schema, path, integer=kind == "integer")
    if kind == "string":
        return _string(schema, path)
    if kind == "boolean":
        _only(schema, path, set())
        return _boolean(path)
    if kind == "null":
        _only(schema, path, set())
        return _null(path)
    raise Unsupported(f"{_describe(path)}: type {kind!r} is not supported (a single type is required)")


def _only(schema: dict, path: str, allowed: set[str]) -> None:
    extra = set(schema) - allowed - {"type", "description", "title", "$schema", "$id", "default", "examples"}
    if extra:
        raise Unsupported(f"{_describe(path)}: keyword(s) {sorted(extra)} not supported with type {schema.get('type')!r}")


def _one_of(checks: list[Checker], path: str) -> Checker:
    where = _describe(path)

    def check(v: Any) -> None:
        n = 0
        for c in checks:
            try:
                c(v)
            except Reject:
                continue
            n += 1
        if n != 1:
            raise Reject(f"{where} must match exactly one of its {len(checks)} alternatives ({n} match)")

    return check


def _boolean(path: str) -> Checker:
    where = _describe(path)

    def check(v: Any) -> None:
        if type(v) is not bool:
            _other(v)
            raise Reject(f"{where} must be a boolean")

    return check


def _null(path: str) -> Checker:
    where = _describe(path)

    def check(v: Any) -> None:
        if v is not None:
            _other(v)
            raise Reject(f"{where} must be null")

    return check


def _string(schema: dict, path: str) -> Checker:
    _only(schema, path, {"maxLength", "enum"})
    where = _describe(path)
    max_len = schema.get("maxLength")
    enum = schema.get("enum")
    if enum is not None and not all(isinstance(e, str) for e in enum):
        raise Unsupported(f"{where}: a string enum must list strings only")
    allowed = frozenset(enum) if enum is not None else None

    def check(v: Any) -> None:
        if type(v) is not str:
            _other(v)
            raise Reject(f"{where} must be a string")
        if max_len is not None and len(v) > max_len:
            raise Reject(f"{where} must be at most {max_len} characters")
        if allowed is not None and v not in allowed:
            raise Reject(f"{where} must be one of {sorted(allowed)}")

    return check


def _number(schema: dict, path: str, *, integer: bool) -> Checker:
    _only(schema, path, {"minimum", "maximum", "enum"})
    where = _describe(path)
    lo, hi = schema.get("minimum"), schema.get("maximum")
    enum = schema.get("enum")
    if enum is not None and not all(type(e) in (int, float) for e in enum):
        raise Unsupported(f"{where}: a numeric enum must list numbers only")
    allowed = frozenset(enum) if enum is not None else None  # 3.0 in {3} is True, as draft 7 wants
    what = "an integer" if integer else "a number"

    def check(v: Any) -> None:
        t = type(v)
        if t is int:
            pass
        elif t is float:
            if v - v != 0.0:  # inf - inf and nan - nan are nan: not finite
                raise Reject(f"{where}: non-finite number (NaN or Inf)")
            if integer and not v.is_integer():
                raise Reject(f"{where} must be {what}")
        else:
            _other(v)
            raise Reject(f"{where} must be {what}")
        if lo is not None and v < lo:
            raise Reject(f"{where} must be >= {lo}")
        if hi is not None and v > hi:
            raise Reject(f"{where} must be <= {hi}")
        if allowed is not None and v not in allowed:
            raise Reject(f"{where} must be one of {sorted(allowed)}")

    return check


def _array(schema: dict, path: str) -> Checker:
    _only(schema, path, {"items", "minItems", "maxItems"})
    where = _describe(path)
    n_min = schema.get("minItems", 0)
    n_max = schema.get("maxItems")
    items = schema.get("items")
    if items is not None and not isinstance(items, dict):
        raise Unsupported(f"{where}: tuple-form items are not supported")
    size = (f"exactly {n_min}" if n_min == n_max else
            f"at least {n_min}" if n_max is None else f"{n_min} to {n_max}")

    def check_len(v: Any) -> None:
        if type(v) is not list:
            _other(v)
            raise Reject(f"{where} must be an array")
        n = len(v)
        if n < n_min or (n_max is not None and n > n_max):
            raise Reject(f"{where} must have {size} items, not {n}")

    if items is None:
        def check_any(v: Any) -> None:
            check_len(v)
            for x in v:
                _finite_anywhere(x, where)
        return check_any

    if set(items) - {"description"} == {"type"} and items["type"] == "number":
        # The hot case: a fixed-size vector of float64. One loop, type and finiteness together.
        def check_numbers(v: Any) -> None:
            if type(v) is not list:
                _other(v)
                raise Reject(f"{where} must be an array")
            n = len(v)
            if n < n_min or (n_max is not None and n > n_max):
                raise Reject(f"{where} must have {size} items, not {n}")
            for x in v:
                if type(x) is float:
                    if x - x != 0.0:
                        raise Reject(f"{where}: non-finite number (NaN or Inf)")
                elif type(x) is not int:
                    _other(x)
                    raise Reject(f"{where} must hold numbers")
        return check_numbers

    item = compile_checker(items, f"{path}[]")

    def check_items(v: Any) -> None:
        check_len(v)
        for x in v:
            item(x)

    return check_items


def _finite_anywhere(v: Any, where: str) -> None:
    """No schema constraint, but floats nested anywhere must still be finite."""
    t = type(v)
    if t is float:
        if v - v != 0.0:
            raise Reject(f"{where}: non-finite number (NaN or Inf)")
    elif t is list:
        for x in v:
            _finite_anywhere(x, where)
    elif t is dict:
        for x in v.values():
            _finite_anywhere(x, where)
    else:
        _other(v)


def _object(schema: dict, path: str) -> Checker:
    _only(schema, path, {"properties", "required", "additionalProperties"})
    where = _describe(path)
    props = {k: compile_checker(s, f"{path}.{k}" if path else k) for k, s in schema.get("properties", {}).items()}
    required = tuple(schema.get("required", ()))
    extra_ok = schema.get("additionalProperties", True)
    if extra_ok not in (True, False):
        raise Unsupported(f"{where}: additionalProperties must be true or false")

    def check(v: Any) -> None:
        if type(v) is not dict:
            _other(v)
            raise Reject(f"{where} must be a map")
        for k in required:
            if k not in v:
                raise Reject(f"{where} must contain {k!r}")
        get = props.get
        for k, x in v.items():
            c = get(k) if type(k) is str else None
            if c is not None:
                c(x)
            elif not extra_ok:
                extra = sorted(repr(e) for e in v if type(e) is not str or e not in props)
                raise Reject(f"{where} must not contain {', '.join(extra)} (additional properties)")
            else:
                _finite_anywhere(x, f"{where}.{k}")

    return check
