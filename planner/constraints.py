"""What a frozen dataclass accepts, declared once on its fields and checked here.

A field says what it accepts in its annotation: ``Annotated[float, Ge(0)] | None``,
``Literal["local", "uniform"]``, ``Annotated[tuple[Scenario, ...], Len(1, 16)]`` (the
``annotated_types`` vocabulary). Two readers use that one declaration: ``check_fields`` here (the
core's ``ValueError`` naming the field, without pydantic) and pydantic at the HTTP boundary, which
builds its request model and OpenAPI schema from the same annotations (``api/schemas.py``).

The rules are stricter than Python's: a ``bool`` is not a number (``"time_budget_s": true`` is a
client's mistake), a ``float`` must be finite, an ``int`` given for a ``float`` must be exact in
float64 (|n| <= 2**53), and ``int`` refuses ``5.0``. A ``tuple[T, ...]`` accepts any sequence but a
string; a dataclass ``T`` accepts a mapping of its fields (checked the same way, unknown keys
refused).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, get_args, get_origin

from annotated_types import BaseMetadata, Ge, GroupedMetadata, Gt, Le, Len, Lt, MaxLen, MinLen

#: Largest integer float64 holds exactly: beyond it no numeric option means what it says.
_EXACT_INT = 2**53

#: Metadata of a field that only Python callers may set (an object, not JSON): the HTTP boundary
#: leaves it out and ``from_mapping`` refuses it.
PYTHON_ONLY = {"json": False}


class _Refused(Exception):  # noqa: N818 - internal signal, never escapes this module
    """A value that does not fit: where (path below the field), what was expected, and how close
    it came (a right type out of range is closer than a wrong type, deeper is closer)."""

    def __init__(self, path: str, expected: str, closeness: int, got: Any) -> None:
        super().__init__(expected)
        self.path, self.expected, self.got = path, expected, got
        self.closeness = closeness + 2 * len(path)


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotations of a dataclass's fields, ``Annotated`` metadata kept."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def json_fields(cls: type) -> tuple[str, ...]:
    """Names of the fields a JSON client may set (all but ``PYTHON_ONLY`` ones)."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("json", True))


def unknown_fields_error(
    given: typing.Iterable[str], accepted: typing.Iterable[str], what: str
) -> ValueError | None:
    """The ``ValueError`` for names that are not fields (``None`` when all are), listing the
    accepted ones."""
    unknown = sorted(set(given) - set(accepted))
    if not unknown:
        return None
    return ValueError(
        f"unknown {what}(s) {', '.join(unknown)}; accepted: {', '.join(sorted(accepted))}"
    )


def check_fields(obj: Any) -> None:
    """Check every field of the frozen dataclass ``obj`` against its annotation (call from
    ``__post_init__``); values accepted in another form (a list for a tuple, a mapping for a
    dataclass) are stored in the declared form.

    Raises:
        ValueError: ``"<field> must be <what it accepts>, got <value>"``.
    """
    for name, tp in field_types(type(obj)).items():
        value = getattr(obj, name)
        try:
            conformed = _conform(value, tp, "")
        except _Refused as exc:
            raise ValueError(
                f"{name}{exc.path} must be {exc.expected}, got {_short(exc.got)}"
            ) from None
        if conformed is not value:
            object.__setattr__(obj, name, conformed)


def _short(value: Any) -> str:
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _conform(value: Any, tp: Any, path: str) -> Any:
    origin = get_origin(tp)
    if origin is typing.Annotated:
        base, *meta = get_args(tp)
        value = _conform(value, base, path)
        _check_bounds(value, _flatten(meta), path)
        return value
    if origin is typing.Union or origin is types.UnionType:
        return _conform_union(value, get_args(tp), path)
    if origin is Literal:
        if isinstance(value, str | int) and any(
            value == a and type(value) is type(a) for a in get_args(tp)
        ):
            return value
        raise _Refused(path, _describe(tp), 0, value)
    if origin is tuple:
        return _conform_tuple(value, get_args(tp), path)
    if origin is Callable or tp is Callable:
        if callable(value):
            return value
        raise _Refused(path, "a callable", 0, value)
    if tp is type(None):
        if value is None:
            return value
        raise _Refused(path, "null", 0, value)
    if tp in (bool, int, float, str):
        return _conform_scalar(value, tp, path)
    if dataclasses.is_dataclass(tp) and isinstance(value, Mapping):
        return _dataclass_from(value, tp, path)
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise _Refused(path, _describe(tp), 0, value)


def _conform_scalar(value: Any, tp: type, path: str) -> Any:
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is str:
        ok = isinstance(value, str)
    elif isinstance(value, bool):
        ok = False
    elif tp is int:
        ok = isinstance(value, int)
    else:  # float
        ok = (isinstance(value, int) and abs(value) <= _EXACT_INT) or (
            isinstance(value, float) and math.isfinite(value)
        )
    if not ok:
        raise _Refused(path, _describe(tp), 0, value)
    return value


def _conform_union(value: Any, alternatives: tuple[Any, ...], path: str) -> Any:
    refusals = []
    for alt in alternatives:
        try:
            return _conform(value, alt, path)
        except _Refused as exc:
            refusals.append(exc)
    best = max(refusals, key=lambda r: r.closeness)
    if sum(r.closeness == best.closeness for r in refusals) == 1 and best.closeness > 0:
        raise best
    described = [_describe(a) for a in alternatives]
    expected = ", ".join(described[:-1]) + " or " + described[-1]
    raise _Refused(path, expected, 0, value)


def _conform_tuple(value: Any, args: tuple[Any, ...], path: str) -> tuple:
    if not isinstance(value, Sequence) or isinstance(value, str | bytes):
        raise _Refused(path, "a sequence", 0, value)
    if len(args) == 2 and args[1] is Ellipsis:
        item_types = (args[0],) * len(value)
    elif len(args) == len(value):
        item_types = args
    else:
        raise _Refused(path, f"a sequence of {len(args)} items", 1, value)
    pairs = enumerate(zip(value, item_types, strict=True))
    items = tuple(_conform(v, t, f"{path}[{i}]") for i, (v, t) in pairs)
    same = isinstance(value, tuple) and all(a is b for a, b in zip(items, value, strict=True))
    return value if same else items


def _dataclass_from(value: Mapping, cls: type, path: str) -> Any:
    """``cls`` from a mapping of its fields, each checked against its annotation, then built (the
    dataclass's own checks apply and name their field)."""
    hints = field_types(cls)
    error = unknown_fields_error(value, hints, "field")
    if error is not None:
        raise _Refused(path, f"a {cls.__name__} ({error})", 2, dict(value))
    kwargs = {k: _conform(v, hints[k], f"{path}.{k}") for k, v in value.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise _Refused(path, f"a valid {cls.__name__} ({exc})", 2, dict(value)) from None


def _flatten(meta: list[Any]) -> list[BaseMetadata]:
    out: list[BaseMetadata] = []
    for m in meta:
        if isinstance(m, GroupedMetadata):  # Interval, Len: their Ge/Le/MinLen/MaxLen parts
            out.extend(_flatten(list(m)))
        elif isinstance(m, BaseMetadata):
            out.append(m)
    return out


_BOUND_WORDS: tuple[tuple[type, str, Callable[[Any, Any], bool]], ...] = (
    (Gt, "greater than", lambda v, b: v > b),
    (Ge, "at least", lambda v, b: v >= b),
    (Lt, "less than", lambda v, b: v < b),
    (Le, "at most", lambda v, b: v <= b),
)


def bounds(tp: Any) -> dict[str, float]:
    """The numeric bounds an annotation declares, by ``annotated_types`` name (``ge``, ``le``…);
    empty when it declares none (``X | None``: those of ``X``)."""
    out: dict[str, float] = {}
    for alt in get_args(tp) if get_origin(tp) in (typing.Union, types.UnionType) else (tp,):
        if get_origin(alt) is typing.Annotated:
            for m in _flatten(list(get_args(alt)[1:])):
                for kind, _, _ in _BOUND_WORDS:
                    if isinstance(m, kind):
                        out[kind.__name__.lower()] = getattr(m, kind.__name__.lower())
    return out


def _check_bounds(value: Any, meta: list[BaseMetadata], path: str) -> None:
    words = []
    ok = True
    for kind, word, holds in _BOUND_WORDS:
        for m in meta:
            if isinstance(m, kind):
                bound = getattr(m, kind.__name__.lower())
                words.append(f"{word} {bound:g}")
                ok = ok and holds(value, bound)
    if not ok:
        raise _Refused(path, " and ".join(words), 1, value)
    size = len(value) if isinstance(value, Sequence) else None
    lo = max((m.min_length for m in meta if isinstance(m, MinLen)), default=0)
    hi = min((m.max_length for m in meta if isinstance(m, MaxLen)), default=None)
    if size is not None and (size < lo or (hi is not None and size > hi)):
        top = "" if hi is None else f" and at most {hi}"
        raise _Refused(path, f"at least {lo}{top} items long", 1, size)


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is typing.Annotated:
        base, *meta = get_args(tp)
        flat = _flatten(meta)
        words = [
            f"{word} {getattr(m, kind.__name__.lower()):g}"
            for kind, word, _ in _BOUND_WORDS
            for m in flat
            if isinstance(m, kind)
        ]
        lengths = [m for m in flat if isinstance(m, Len | MinLen | MaxLen)]
        if lengths:
            lo = max((m.min_length for m in flat if isinstance(m, MinLen)), default=0)
            hi = min((m.max_length for m in flat if isinstance(m, MaxLen)), default=None)
            words.append(f"of {lo} to {hi} items" if hi is not None else f"of {lo}+ items")
        return " ".join([_describe(base), *words])
    if origin is typing.Union or origin is types.UnionType:
        return " or ".join(_describe(a) for a in get_args(tp))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        item = get_args(tp)[0]
        if dataclasses.is_dataclass(item):
            return f"a sequence of {item.__name__} (or mappings of its fields)"
        return f"a sequence of {_describe(item)}"
    if origin is Callable or tp is Callable:
        return "a callable"
    names = {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}
    if tp in names:
        return names[tp]
    if tp is type(None):
        return "null"
    return f"a {getattr(tp, '__name__', repr(tp))}"
