"""Typed dataclasses built from plain data (TOML tables, msgpack maps), validated on the way in.

One declaration serves the config files and the wire messages: `build(cls, data)` checks every
key against the dataclass's type hints and the bounds declared with `param(...)`, and raises
one `SchemaError` naming the key path, what was expected and what was found. `to_plain`
goes back to plain data (dicts, lists, numbers) for TOML or msgpack.

The wire's hot path does not call `build`: `wire_struct(cls)` turns the same type hints and
`param(...)` bounds into a msgspec Struct whose types carry the bounds as `msgspec.Meta`
constraints, which msgspec checks in C while it decodes, and `from_wire(cls)` makes the
dataclass from it (app/bus/wire.py says why). These are the two validations,
held to the same decisions by tests/bus/test_wire_equivalence.py.

`build` validates one way, field by field, with no faster path beside it, because none of its
callers builds in a loop: the config loader (`load_config` at a process's start and per SIGHUP
reload, `load_bus` per operator command) and the wire's `checked_decode`, which runs only for a
message msgspec refused, to name why. There a per-field fast path costs more than it saves
(this 2-core host, medians of interleaved runs): the first `load_config()` of a process takes
9.9 ms with one and 9.5 ms without (its converters are made per class, on first use), a refused
message 88 us through `checked_decode` with one and 84 us without (a failed try before the
checked pass). It pays only for a class built again and again in one process (`build(Config)`
0.37 ms against 1.06 ms, a valid message 3 to 6 times faster), which no caller does: valid
messages decode through `wire_struct` and `from_wire`.
"""

from __future__ import annotations

import functools
import math
import sys
import types
import typing
from collections.abc import Callable
from dataclasses import MISSING, Field, field, fields, is_dataclass
from typing import Annotated, Any, Literal, TypeVar, Union, get_args, get_origin

import msgspec
import numpy as np

from ttbot.errors import SchemaError

T = TypeVar("T")
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1  # integers travel as msgpack int64
FLOAT_MAX = sys.float_info.max


class _Text(str):
    """A description shown as it is in an error (not quoted like a found value)."""

    def __repr__(self) -> str:
        return str(self)


def param(
    default: Any = MISSING,
    *,
    ge: float | None = None,
    le: float | None = None,
    gt: float | None = None,
    lt: float | None = None,
    length: int | None = None,
    min_length: int | None = None,
    max_length: int | None = None,
    meaning: str | None = None,
) -> Any:
    """A dataclass field with bounds (applied to a number or to each number of a sequence).

    The lengths bound a sequence, a table or a string at this level; `meaning` names what the
    value stands for (a time, a position...), for the checks of app/bus/meaning.py."""
    meta = {
        "ge": ge,
        "le": le,
        "gt": gt,
        "lt": lt,
        "length": length,
        "min_length": min_length,
        "max_length": max_length,
        "meaning": meaning,
    }
    if default is MISSING:
        return field(metadata=meta)
    if isinstance(default, list | dict):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


@functools.cache
def _init_fields(cls: type) -> tuple[Field, ...]:
    return tuple(f for f in fields(cls) if f.init)


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def build(cls: type[T], data: Any, path: str = "") -> T:
    """Build dataclass `cls` from a mapping, validating every value; raises SchemaError naming the
    first bad value's key path."""
    if not isinstance(data, dict):
        raise SchemaError(path, f"a table of {cls.__name__}", data)
    hints = _hints(cls)
    known = _init_fields(cls)
    names = {f.name for f in known}
    for key in data:
        if key not in names:
            where = _join(path, key) if isinstance(key, str) else path
            raise SchemaError(where, f"one of the keys {', '.join(sorted(names))}", _Text("an unknown key"))
    kwargs: dict[str, Any] = {}
    for f in known:
        if f.name not in data:
            if f.default is MISSING and f.default_factory is MISSING:
                raise SchemaError(_join(path, f.name), _describe(hints[f.name]), _Text("nothing (missing key)"))
            continue
        kwargs[f.name] = _convert(hints[f.name], data[f.name], _join(path, f.name), f.metadata)
    try:
        return cls(**kwargs)
    except SchemaError as err:
        raise SchemaError(_join(path, err.path), err.expected, err.found) from None


def _convert(tp: Any, value: Any, path: str, meta: Any) -> Any:
    origin = get_origin(tp)
    if origin is Union or origin is types.UnionType:
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, path, meta)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices or type(value) is not type(choices[0]):
            raise SchemaError(path, "one of " + ", ".join(repr(c) for c in choices), value)
        return value
    if origin in (tuple, list):
        return _convert_sequence(tp, origin, value, path, meta)
    if origin is dict:
        _key_tp, val_tp = get_args(tp)
        if not isinstance(value, dict):
            raise SchemaError(path, "a table", value)
        if meta.get("max_length") is not None and len(value) > meta["max_length"]:
            raise SchemaError(path, f"a table of at most {meta['max_length']} keys", _Text(f"{len(value)} keys"))
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise SchemaError(path, "string keys", k)
            out[k] = _convert(val_tp, v, _join(path, k), {b: meta.get(b) for b in ("ge", "le", "gt", "lt")})
        return out
    if is_dataclass(tp):
        return build(tp, value, path)
    return _convert_scalar(tp, value, path, meta)


def _convert_sequence(tp: Any, origin: type, value: Any, path: str, meta: Any) -> Any:
    if not isinstance(value, list | tuple):
        raise SchemaError(path, _describe(tp), value)
    args = get_args(tp)
    if origin is tuple and args and args[-1] is not Ellipsis:
        element_types = list(args)
        if len(value) != len(element_types):
            raise SchemaError(path, f"{len(element_types)} values", value)
    else:
        element_types = [args[0] if args else Any] * len(value)
    length, min_length = meta.get("length"), meta.get("min_length")
    if length is not None and len(value) != length:
        raise SchemaError(path, f"a list of {length} values", value)
    if min_length is not None and len(value) < min_length:
        raise SchemaError(path, f"a list of at least {min_length} values", value)
    if meta.get("max_length") is not None and len(value) > meta["max_length"]:
        raise SchemaError(path, f"a list of at most {meta['max_length']} values", _Text(f"{len(value)} values"))
    bounds = {k: meta.get(k) for k in ("ge", "le", "gt", "lt")}  # lengths apply to this level only
    if args and args[-1] is Ellipsis and args[0] is float and _all_good_numbers(value, bounds):
        return tuple(map(float, value)) if origin is tuple else [float(v) for v in value]
    items = [
        _convert(et, v, _join(path, i), bounds) for i, (et, v) in enumerate(zip(element_types, value, strict=True))
    ]
    return tuple(items) if origin is tuple else items


def _all_good_numbers(value: list | tuple, bounds: dict[str, Any]) -> bool:
    """Whether every element is a finite number within bounds: long float lists (a trajectory's
    knots) are checked at once; on False the element-wise path names the first bad one."""
    if not all(type(v) is float or type(v) is int for v in value):
        return False
    x = np.asarray(value, float)
    ok = np.isfinite(x)
    for key, test in (("ge", np.greater_equal), ("le", np.less_equal), ("gt", np.greater), ("lt", np.less)):
        if bounds.get(key) is not None:
            ok &= test(x, bounds[key])
    return bool(ok.all())


def _convert_scalar(tp: Any, value: Any, path: str, meta: Any) -> Any:
    if tp is bool:
        if not isinstance(value, bool):
            raise SchemaError(path, "true or false", value)
        return value
    if tp is int:
        if not isinstance(value, int) or isinstance(value, bool):
            raise SchemaError(path, "an integer" + _bounds(meta), value)
        if not INT64_MIN <= value <= INT64_MAX:
            raise SchemaError(path, "a 64-bit integer", value)
        _check_bounds(value, path, meta, "an integer")
        return value
    if tp is float:
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise SchemaError(path, "a number" + _bounds(meta), value)
        number = float(value)
        if not math.isfinite(number):
            raise SchemaError(path, "a finite number", value)
        _check_bounds(number, path, meta, "a number")
        return number
    if tp is str:
        if not isinstance(value, str):
            raise SchemaError(path, "a string", value)
        if meta.get("max_length") is not None and len(value) > meta["max_length"]:
            raise SchemaError(path, f"a string of at most {meta['max_length']} characters", _Text(f"{len(value)}"))
        return value
    if tp is Any:
        return value
    raise TypeError(f"schema type {tp!r} at {path} is not supported")


def _check_bounds(number: float, path: str, meta: Any, kind: str) -> None:
    ge, le, gt, lt = meta.get("ge"), meta.get("le"), meta.get("gt"), meta.get("lt")
    ok = (
        (ge is None or number >= ge)
        and (le is None or number <= le)
        and (gt is None or number > gt)
        and (lt is None or number < lt)
    )
    if not ok:
        raise SchemaError(path, kind + _bounds(meta), number)


def _bounds(meta: Any) -> str:
    parts = []
    for key, sign in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            parts.append(f"{sign} {meta[key]:g}")
    return " " + " and ".join(parts) if parts else ""


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin in (tuple, list):
        return "a list"
    if origin is dict or is_dataclass(tp):
        return "a table"
    if origin is Literal:
        return "one of " + ", ".join(repr(c) for c in get_args(tp))
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


_PLAIN = (float, int, str, bool)


def to_plain(value: Any) -> Any:
    """Dataclasses, tuples and numpy values as dicts, lists and Python numbers."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in fields(value) if f.init}
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        if all(type(v) in _PLAIN for v in value):  # the usual case, e.g. a trajectory's knots
            return list(value)
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


# The wire's decoding, generated from the same declarations. msgspec decodes a body into a Struct
# whose types say what `build` checks, so that it accepts exactly what `build` accepts, with the
# same values: a float is finite and within the field's bounds (Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)
# when it has none: msgspec's bound checks refuse nan, and a finite bound refuses inf), an int
# is a 64-bit one within them (bool is not an int, nor a float), a sequence's, string's or table's
# length bounds hold at its own level and the number bounds at its elements, and an unknown key
# is refused. tests/bus/test_wire_equivalence.py holds the two paths to the same decisions.
_BOUNDS = ("ge", "le", "gt", "lt")


@functools.cache
def wire_struct(cls: type, extra: tuple[tuple[str, Any, Any], ...] = ()) -> type[msgspec.Struct]:
    """A msgspec Struct of dataclass cls's fields, typed so that msgspec accepts what `build` does;
    `extra` adds (name, type, default) fields (a wire envelope's), last."""
    hints = _hints(cls)
    spec: list[tuple[str, Any, Any]] = []
    for f in fields(cls):
        if not f.init:
            raise TypeError(f"{cls.__name__}.{f.name}: a field that is not an __init__ argument cannot travel")
        hint = hints[f.name]
        tp = wire_struct(hint) if is_dataclass(hint) else _wire_type(hint, f.metadata, f"{cls.__name__}.{f.name}")
        if f.default is not MISSING:
            spec.append((f.name, tp, msgspec.field(default=f.default)))
        elif f.default_factory is not MISSING:
            spec.append((f.name, tp, msgspec.field(default_factory=f.default_factory)))
        else:
            spec.append((f.name, tp))
    spec.extend(extra)
    return msgspec.defstruct(f"{cls.__name__}Wire", spec, kw_only=True, forbid_unknown_fields=True)


def _wire_type(tp: Any, meta: Any, where: str) -> Any:
    """The msgspec type of a value of type tp with param metadata meta (as `_convert` reads it)."""
    bounds = {k: meta.get(k) for k in _BOUNDS}
    origin = get_origin(tp)
    if tp is float:
        return Annotated[float, msgspec.Meta(**_float_bounds(**bounds))]
    if tp is int:
        return Annotated[int, msgspec.Meta(**_int_bounds(**bounds))]
    if tp is str:
        longest = meta.get("max_length")
        return str if longest is None else Annotated[str, msgspec.Meta(max_length=longest)]
    if tp is bool or tp is Any or origin is Literal:
        return tp
    if origin in (tuple, list):
        return _wire_sequence(tp, origin, meta, bounds, where)
    if (origin is Union or origin is types.UnionType) and type(None) in get_args(tp):
        inner = [a for a in get_args(tp) if a is not type(None)]
        if len(inner) == 1:
            return _wire_type(inner[0], meta, where) | None
    if origin is dict and get_args(tp)[0] is str:
        table = dict[str, _wire_type(get_args(tp)[1], bounds, where)]  # type: ignore[misc]
        longest = meta.get("max_length")
        return table if longest is None else Annotated[table, msgspec.Meta(max_length=longest)]
    raise TypeError(f"{where}: schema type {tp!r} has no wire form")  # a dataclass travels as a field only


def _wire_sequence(tp: Any, origin: type, meta: Any, bounds: dict[str, Any], where: str) -> Any:
    args = get_args(tp)
    if origin is tuple and args and args[-1] is not Ellipsis:
        out: Any = tuple[tuple(_wire_type(a, bounds, where) for a in args)]  # msgspec checks the length
    else:
        each = _wire_type(args[0], bounds, where) if args else Any
        out = tuple[each, ...] if origin is tuple else list[each]
    length, shortest, longest = meta.get("length"), meta.get("min_length"), meta.get("max_length")
    low = max(x for x in (length, shortest, 0) if x is not None)
    high = min((x for x in (length, longest) if x is not None), default=None)
    if low == 0 and high is None:
        return out
    return Annotated[out, msgspec.Meta(min_length=low, max_length=high)]


def _float_bounds(ge: Any, le: Any, gt: Any, lt: Any) -> dict[str, float]:
    """The one lower and one upper bound msgspec takes, both finite (which refuses nan and inf)."""
    low = {"gt": gt} if gt is not None and (ge is None or gt >= ge) else {"ge": -FLOAT_MAX if ge is None else ge}
    high = {"lt": lt} if lt is not None and (le is None or lt <= le) else {"le": FLOAT_MAX if le is None else le}
    return {**low, **high}


def _int_bounds(ge: Any, le: Any, gt: Any, lt: Any) -> dict[str, int]:
    """The bounds as the integers they allow, within int64 (x > 2.5 is x >= 3; x < 3 is x <= 2)."""
    lows = [INT64_MIN] + ([math.ceil(ge)] if ge is not None else []) + ([math.floor(gt) + 1] if gt is not None else [])
    highs = [INT64_MAX] + ([math.floor(le)] if le is not None else []) + ([math.ceil(lt) - 1] if lt is not None else [])
    return {"ge": max(lows), "le": min(highs)}


@functools.cache
def from_wire(cls: type[T]) -> Callable[[dict[str, Any]], T]:
    """Fields (msgspec.structs.asdict of a `wire_struct(cls)`, without its extra fields) -> the
    instance cls(**fields) makes: its fields set as __init__ sets them, then its __post_init__.

    The values are checked already and of the right types: only dataclass fields are converted,
    from their Structs, and __init__ is not called again (it costs more than the decoding)."""
    hints = _hints(cls)
    nested = tuple((f.name, from_wire(hints[f.name])) for f in fields(cls) if is_dataclass(hints[f.name]))
    post_init = getattr(cls, "__post_init__", None)
    new, set_attr, asdict = object.__new__, object.__setattr__, msgspec.structs.asdict

    def make(values: dict[str, Any]) -> T:
        for name, inner in nested:
            values[name] = inner(asdict(values[name]))
        obj = new(cls)
        set_attr(obj, "__dict__", values)  # a frozen dataclass's __init__ sets its fields past __setattr__ too
        if post_init is not None:
            post_init(obj)
        return obj

    return make
