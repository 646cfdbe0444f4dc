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

#: Largest integer float64 holds exactly: beyond it no numeric option means what it says (the HTTP
#: boundary applies the same rule to JSON integers given for a float).
EXACT_INT = 2**53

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
    for name, check in _field_checks(type(obj)):
        value = getattr(obj, name)
        try:
            conformed = check(value, "")
        except _Refused as exc:
            raise ValueError(
                f"{name}{exc.path} must be {exc.expected}, got {short_repr(exc.got)}"
            ) from None
        if conformed is not value:
            object.__setattr__(obj, name, conformed)


def short_repr(value: Any) -> str:
    """``repr`` of a refused value for a message: cut at 80 characters; a huge integer by its
    size (its digits could be thousands, and turning it into text may itself fail)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


#: A compiled check: ``(value, path) -> value`` in its declared form, or ``_Refused``.
_Check = Callable[[Any, str], Any]


@functools.cache
def _field_checks(cls: type) -> tuple[tuple[str, _Check], ...]:
    return tuple((name, _checker(tp)) for name, tp in field_types(cls).items())


@functools.cache
def _checker(tp: Any) -> _Check:
    """The check of one annotation, built once: a query constructs its options on every call,
    and reading the annotation each time cost 40x the old hand-written checks (1 ms a query)."""
    origin = get_origin(tp)
    if origin is typing.Annotated:
        base, meta = _split(tp)
        return _bounded(_checker(base), meta)
    if origin is typing.Union or origin is types.UnionType:
        return _union(get_args(tp))
    if origin is Literal:
        allowed = get_args(tp)
        return _predicate(
            lambda v: any(v == a and type(v) is type(a) for a in allowed), _describe(tp)
        )
    if origin is tuple:
        return _sequence(get_args(tp))
    if origin is Callable or tp is Callable:
        return _predicate(callable, "a callable")
    if tp is type(None):
        return _predicate(lambda v: v is None, "null")
    if tp in _SCALARS:
        return _predicate(_SCALARS[tp], _describe(tp))
    if dataclasses.is_dataclass(tp):
        return _dataclass(tp)
    if isinstance(tp, type):
        return _predicate(lambda v: isinstance(v, tp), _describe(tp))
    raise TypeError(f"planner.constraints cannot check {tp!r}")


def _is_float(v: Any) -> bool:
    if isinstance(v, float):
        return math.isfinite(v)
    return isinstance(v, int) and not isinstance(v, bool) and abs(v) <= EXACT_INT


_SCALARS: dict[type, Callable[[Any], bool]] = {
    bool: lambda v: isinstance(v, bool),
    str: lambda v: isinstance(v, str),
    int: lambda v: isinstance(v, int) and not isinstance(v, bool),
    float: _is_float,
}


def _predicate(holds: Callable[[Any], bool], expected: str) -> _Check:
    def check(value: Any, path: str) -> Any:
        if holds(value):
            return value
        raise _Refused(path, expected, 0, value)

    return check


def _bounded(base: _Check, meta: tuple[BaseMetadata, ...]) -> _Check:
    tests = [
        (holds, getattr(m, kind.__name__.lower()))
        for kind, _, holds in _BOUND_WORDS
        for m in meta
        if isinstance(m, kind)
    ]
    words = " and ".join(
        f"{word} {getattr(m, kind.__name__.lower()):g}"
        for kind, word, _ in _BOUND_WORDS
        for m in meta
        if isinstance(m, kind)
    )
    lo = max((m.min_length for m in meta if isinstance(m, MinLen)), default=0)
    hi = min((m.max_length for m in meta if isinstance(m, MaxLen)), default=None)
    sized = any(isinstance(m, MinLen | MaxLen) for m in meta)

    def check(value: Any, path: str) -> Any:
        value = base(value, path)
        if not all(holds(value, bound) for holds, bound in tests):
            raise _Refused(path, words, 1, value)
        if sized and (len(value) < lo or (hi is not None and len(value) > hi)):
            top = "" if hi is None else f" and at most {hi}"
            raise _Refused(path, f"at least {lo}{top} items long", 1, len(value))
        return value

    return check


def _union(alternatives: tuple[Any, ...]) -> _Check:
    checks = [_checker(a) for a in alternatives if a is not type(None)]
    nullable = type(None) in alternatives

    def check(value: Any, path: str) -> Any:
        if value is None and nullable:  # most options are unset: no refusals to raise
            return value
        refusals = [_Refused(path, "null", 0, value)] if nullable else []
        for alt in checks:
            try:
                return alt(value, path)
            except _Refused as exc:
                refusals.append(exc)
        # The refusal of the alternative the value came closest to, when one did (a number out
        # of range, a bad item of a sequence); else what every alternative would take.
        best = max(refusals, key=lambda r: r.closeness)
        if sum(r.closeness == best.closeness for r in refusals) == 1 and best.closeness > 0:
            raise best
        described = [_describe(a) for a in alternatives]
        raise _Refused(path, ", ".join(described[:-1]) + " or " + described[-1], 0, value)

    return check


def _sequence(args: tuple[Any, ...]) -> _Check:
    if len(args) == 2 and args[1] is Ellipsis:
        item, fixed = _checker(args[0]), None
    else:
        item, fixed = None, [_checker(a) for a in args]

    def check(value: Any, path: str) -> tuple:
        if not isinstance(value, Sequence) or isinstance(value, str | bytes):
            raise _Refused(path, "a sequence", 0, value)
        if fixed is not None and len(fixed) != len(value):
            raise _Refused(path, f"a sequence of {len(fixed)} items", 1, value)
        items = tuple(
            (item or fixed[i])(v, f"{path}[{i}]")  # type: ignore[index]
            for i, v in enumerate(value)
        )
        same = isinstance(value, tuple) and all(a is b for a, b in zip(items, value, strict=True))
        return value if same else items

    return check


def _dataclass(cls: type) -> _Check:
    """An instance of ``cls``, or ``cls`` from a mapping of its fields, each checked against its
    annotation, then built (the dataclass's own checks apply and name their field)."""

    def check(value: Any, path: str) -> Any:
        if isinstance(value, cls):
            return value
        if not isinstance(value, Mapping):
            raise _Refused(path, _describe(cls), 0, value)
        fields = dict(_field_checks(cls))
        error = unknown_fields_error(value, fields, "field")
        if error is not None:
            raise _Refused(path, f"a {cls.__name__} ({error})", 2, dict(value))
        kwargs = {k: fields[k](v, f"{path}.{k}") for k, v in value.items()}
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise _Refused(path, f"a valid {cls.__name__} ({exc})", 2, dict(value)) from None

    return check


@functools.cache
def _split(tp: Any) -> tuple[Any, tuple[BaseMetadata, ...]]:
    """An ``Annotated`` type's base and its metadata, flattened (cached: ``GroupedMetadata`` is a
    runtime-checkable protocol, whose ``isinstance`` costs ~40 µs here)."""
    base, *meta = get_args(tp)
    return base, tuple(_flatten(meta))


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
