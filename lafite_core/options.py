"""Declared options: one schema per option set, one validator, one description.

Every option set in Lafite (the config file's sections, an LLM teacher's ``feedback.options``,
the oracle's thresholds and noise, the keyboard and browser teachers, each scheduler) is a
dataclass whose fields say the type, the default and the bounds (:func:`option`) and whose
attribute docstrings say what it means. :func:`parse_options` checks a plain dict (from YAML)
against it and builds the dataclass; :func:`describe_options` gives the same declaration as data
(``lafite plugins --json``); :func:`declare_options` attaches one to a plugin's factory.

Errors are one line naming the key path, the value received and what is valid. Their wording
comes from a :class:`Wording`: new option sets use :data:`OPTIONS`; the config file, the oracle
and the schedulers keep the wording their errors always had (:data:`CONFIG`, :data:`BOUNDS`,
:data:`SCHEDULE`), so messages users have seen (and scripts that match them) do not change.

Why a small helper on dataclasses and not pydantic: every option set already is a dataclass
that the code reads attribute by attribute, the checks needed are types, bounds and choices
(~150 lines here), strict types are the point (YAML's ``true`` is not the integer 1, ``"4"`` is
not 4, which pydantic's default mode accepts) and the one-line messages above are kept word for
word, which would mean translating each pydantic error type back.

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Mine:
    ...     move: float = option(0.02, gt=0)
    ...     '''Metres that count as a move.'''
    ...     mode: str = option("fast", choices=("fast", "slow"))
    >>> parse_options(Mine, {"move": 1}, "feedback.options")
    Mine(move=1.0, mode='fast')
    >>> parse_options(Mine, {"move": 0}, "feedback.options")
    Traceback (most recent call last):
    ...
    ValueError: feedback.options.move: must be > 0, received 0.0
    >>> [(d["name"], d["type"], d["default"], d["constraint"]) for d in describe_options(Mine)]
    [('move', 'float', 0.02, '> 0'), ('mode', 'str', 'fast', "one of ['fast', 'slow']")]
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import operator
import textwrap
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

T = TypeVar("T")
_META = "lafite"


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""``option()``'s default when none is given: the option must be set."""


def option(
    default: Any = REQUIRED,
    *,
    default_factory: Callable[[], Any] | None = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    convert: Callable[[Any, str], Any] | None = None,
) -> Any:
    """A dataclass field with bounds (``ge``, ``gt``, ``le``, ``lt``), ``choices``, or a
    ``convert(value, path)`` that checks and returns the value itself (raising ``ValueError``)."""
    meta = {_META: {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "convert": convert}}
    if default_factory is not None:
        return field(default_factory=default_factory, metadata=meta)
    if default is REQUIRED:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Wording:
    """Templates of the error messages (``{path}`` is ``where.key``)."""

    unknown: str = "{where}: unknown option {key!r}; valid options are {valid}"
    wrong_type: str = "{path}: expected {expected}, received {value!r}"
    bound: str = "{path}: must be {bound}, received {value!r}"
    choice: str = "{path}: expected one of {choices}, received {value!r}"
    missing: str = "{where}.{key}: required{about}"
    names: Mapping[type, str] = field(default_factory=dict)
    """How a type is named in ``{expected}`` (default: its Python name)."""


OPTIONS = Wording()
"""Plugin and LLM options: ``feedback.options.timeout_s: expected float, received 'soon'``."""
_ARTICLES = {
    int: "an integer",
    float: "a number",
    str: "a string",
    bool: "true/false",
    dict: "a mapping",
    list: "a list",
}
CONFIG = Wording(unknown="{path}: unknown key; valid keys are {valid}", names=_ARTICLES)
"""The config file: ``env.num_envs: expected an integer, received 'four'``."""
BOUNDS = Wording(bound="{path} must be {bound}; received {value!r}")
"""The rule oracle: ``feedback.options.move must be > 0; received -1``."""
SCHEDULE = Wording(
    unknown="{where}: unknown option(s) {keys} for {owner}; valid: {valid}",
    wrong_type="{path} must be {expected}{space}{bound}; received {value!r}",
    bound="{path} must be {expected}{space}{bound}; received {value!r}",
    choice="{path} must be one of {choices}; received {value!r}",
    missing="{where}: {owner} missing required option {key!r}",  # (no {about}: the option's doc is in --json)
    names=_ARTICLES,
)
"""Schedulers: ``feedback.schedule.k must be an integer >= 1; received 0``."""


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _members(t: Any) -> tuple[Any, ...]:
    if isinstance(t, tuple):
        return t
    if isinstance(t, types.UnionType) or typing.get_origin(t) is typing.Union:
        return typing.get_args(t)
    return (t,)


def _base(t: Any) -> Any:
    return typing.get_origin(t) or t


def _type_ok(value: Any, t: Any) -> bool:
    for m in _members(t):
        if m is type(None):
            if value is None:
                return True
            continue
        b = _base(m)
        if b is Any:
            return True
        if isinstance(value, bool) and b is not bool:
            continue
        if b is float and isinstance(value, int | float):
            return True
        if isinstance(b, type) and isinstance(value, b):
            return True
    return False


def _type_name(t: Any, wording: Wording) -> str:
    names = [wording.names.get(_base(m), getattr(_base(m), "__name__", str(m))) for m in _members(t)]
    return " or ".join(n for n in names if n != "NoneType") or "None"


def _bound_text(meta: Mapping[str, Any]) -> str:
    ge, gt, le, lt = meta.get("ge"), meta.get("gt"), meta.get("le"), meta.get("lt")
    if (ge is not None or gt is not None) and (le is not None or lt is not None):
        lo, hi = ("[", ge) if ge is not None else ("(", gt), ("]", le) if le is not None else (")", lt)
        return f"in {lo[0]}{lo[1]}, {hi[1]}{hi[0]}"
    for key, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
        if meta.get(key) is not None:
            return f"{sym} {meta[key]}"
    return ""


def _in_bounds(value: Any, meta: Mapping[str, Any]) -> bool:
    if not isinstance(value, int | float) or isinstance(value, bool):
        return True
    checks = (("ge", operator.ge), ("gt", operator.gt), ("le", operator.le), ("lt", operator.lt))
    return all(meta.get(k) is None or bool(test(value, meta[k])) for k, test in checks)


def check_value(
    path: str, value: Any, t: Any, meta: Mapping[str, Any] | None = None, wording: Wording = OPTIONS
) -> Any:
    """``value`` checked against type ``t`` and the bounds/choices in ``meta``; returns it (an
    integer given for a ``float`` comes back as a float). Raises ``ValueError`` with one line."""
    meta = meta or {}
    bound = _bound_text(meta)
    fill = {"path": path, "value": value, "bound": bound, "space": " " if bound else ""}
    if meta.get("convert") is not None:
        return meta["convert"](value, path)
    if not _type_ok(value, t):
        if meta.get("choices") is not None:  # the valid values say more than their type
            yaml_bool = " (YAML reads yes/no/on/off as true/false: quote the word)" if isinstance(value, bool) else ""
            raise ValueError(wording.choice.format(choices=list(meta["choices"]), **fill) + yaml_bool)
        raise ValueError(wording.wrong_type.format(expected=_type_name(t, wording), **fill))
    bases = [_base(m) for m in _members(t)]
    if float in bases and int not in bases and isinstance(value, int) and not isinstance(value, bool):
        value = fill["value"] = float(value)
    if meta.get("choices") is not None and value not in meta["choices"]:
        raise ValueError(wording.choice.format(choices=list(meta["choices"]), **fill))
    if not _in_bounds(value, meta):
        raise ValueError(wording.bound.format(expected=_type_name(t, wording), **fill))
    return value


def _nested(t: Any) -> type | None:
    """The dataclass in a field's annotation (``Inner`` or ``Inner | None``), if any."""
    return next((m for m in _members(t) if isinstance(m, type) and dataclasses.is_dataclass(m)), None)


def _fields(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _unknown(wording: Wording, where: str, unknown: list[Any], valid: Any, owner: str = "") -> ValueError:
    """The one-line error for ``unknown`` keys (the first is named) where ``valid`` are allowed."""
    key = unknown[0]
    path = f"{where}.{key}" if where else str(key)
    keys = sorted(map(str, unknown))
    msg = wording.unknown.format(where=where, path=path, key=key, keys=keys, owner=owner, valid=sorted(valid))
    return ValueError(msg)


def parse_options(
    cls: type[T], data: Mapping[str, Any] | None, where: str, wording: Wording = OPTIONS, owner: str = ""
) -> T:
    """Build ``cls`` (a dataclass declared with :func:`option` fields) from ``data``.

    Unknown keys, wrong types, values out of bounds and missing required options raise
    ``ValueError`` with one line; nested dataclass fields are parsed the same way.
    """
    if data is None:  # a factory called without options (a nested section may not be null: see below)
        data = {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{where or 'the config'}: expected a mapping, received {data!r}")
    hints = _hints(cls)
    fields = {f.name: f for f in _fields(cls)}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise _unknown(wording, where, unknown, fields, owner)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else str(key)
        t, f = hints[key], fields[key]
        nested = _nested(t)
        if nested is not None and not (value is None and type(None) in _members(t)):
            if isinstance(value, nested):
                kwargs[key] = value
            elif isinstance(value, Mapping):
                kwargs[key] = parse_options(nested, value, path, wording)
            else:
                raise ValueError(f"{path}: expected a mapping, received {value!r}")
        else:
            kwargs[key] = check_value(path, value, t, f.metadata.get(_META), wording)
    for name, f in fields.items():
        if name not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            doc = attribute_docs(cls).get(name, "").replace("``", "").rstrip(".")  # type: ignore[arg-type]
            about = f" ({doc[:1].lower()}{doc[1:]})" if doc else ""
            raise ValueError(wording.missing.format(where=where, key=name, owner=owner, about=about))
    return cls(**kwargs)


def parse_split(
    classes: tuple[type, ...], data: Mapping[str, Any] | None, where: str, wording: Wording = OPTIONS
) -> tuple[Any, ...]:
    """One option set declared by several dataclasses (the oracle's thresholds and its noise):
    each key goes to the class that declares it; an unknown key names all of them as valid."""
    if data is not None and not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a mapping, received {data!r}")
    data = dict(data or {})
    names = [{f.name for f in _fields(c)} for c in classes]
    unknown = [k for k in data if not any(k in n for n in names)]
    if unknown:
        raise _unknown(wording, where, unknown, set().union(*names))
    return tuple(
        parse_options(c, {k: v for k, v in data.items() if k in n}, where, wording) for c, n in zip(classes, names)
    )


def check_fields(obj: Any, where: str, wording: Wording = OPTIONS) -> None:
    """Check a constructed dataclass's own values against its declaration (for ``__post_init__``,
    so that building it in code is held to the same bounds as building it from a config)."""
    hints = _hints(type(obj))
    for f in _fields(type(obj)):
        meta = f.metadata.get(_META)
        if meta is not None:
            check_value(f"{where}.{f.name}", getattr(obj, f.name), hints[f.name], meta, wording)


@functools.cache
def attribute_docs(cls: type) -> dict[str, str]:
    """Each field's docstring: the string after it in the class body, else its line in the
    class docstring's ``Attributes:`` section."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__[:-1]):
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for a, b in zip(body, body[1:]):
            if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr):
                if isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
                    docs[a.target.id] = " ".join(inspect.cleandoc(b.value.value).split())
        section = (inspect.getdoc(klass) or "").split("Attributes:", 1)
        if len(section) == 2:
            current = None
            for line in section[1].splitlines():
                if line.strip() and not line.startswith(" "):
                    break  # the next section (Example:, Note: ...)
                name, sep, text = line.strip().partition(": ")
                if sep and line.startswith("    ") and not line.startswith("        ") and name.isidentifier():
                    current = None if name in docs else name  # a field's own docstring wins
                    if current:
                        docs[name] = text.strip()
                elif current and line.strip():
                    docs[current] += " " + line.strip()
    return docs


def describe_options(cls: type | tuple[type, ...]) -> list[dict[str, Any]]:
    """The declaration as data: name, type, default, constraint and doc of every option."""
    out: list[dict[str, Any]] = []
    for klass in cls if isinstance(cls, tuple) else (cls,):
        hints, docs = _hints(klass), attribute_docs(klass)
        for f in _fields(klass):
            meta = f.metadata.get(_META, {})
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                default = None
            if dataclasses.is_dataclass(default):
                default = dataclasses.asdict(default)  # type: ignore[arg-type]
            nested = _nested(hints[f.name])
            constraint = _bound_text(meta)
            if meta.get("choices") is not None:
                constraint = f"one of {list(meta['choices'])}"
            out.append(
                {
                    "name": f.name,
                    "type": _type_name(hints[f.name], OPTIONS)
                    + (" or None" if type(None) in _members(hints[f.name]) else ""),
                    "default": default,
                    "required": f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING,
                    "constraint": constraint,
                    "doc": docs.get(f.name, ""),
                    **({"options": describe_options(nested)} if nested is not None else {}),
                }
            )
    return out


def declare_options(
    cls: type | tuple[type, ...], where: str = "feedback.options", wording: Wording = OPTIONS
) -> Callable[[T], T]:
    """Decorate a source factory ``factory(task, options, ctx)`` (or a scheduler factory
    ``factory(num_envs, options)``): it receives ``cls`` parsed from the config's dict instead of
    the dict, and ``lafite plugins --json`` shows the declared options.

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass(frozen=True)
        ... class Opts:
        ...     k: int = option(4, ge=1)
        >>> @declare_options(Opts)
        ... def make(task, options, ctx=None):
        ...     return options.k
        >>> make(None, {"k": 2}), make.options.__name__
        (2, 'Opts')
    """

    def wrap(factory: Any) -> Any:
        @functools.wraps(factory)
        def make(*args: Any, **kw: Any) -> Any:
            by_name = "options" in kw
            options = kw.pop("options") if by_name else (args[1] if len(args) > 1 else None)
            if isinstance(cls, tuple):
                if not (isinstance(options, tuple) and len(options) == len(cls)):
                    options = parse_split(cls, options, where, wording)
            elif not isinstance(options, cls):
                options = parse_options(cls, options, where, wording, owner=getattr(factory, "__name__", ""))
            if by_name or len(args) < 2:
                return factory(*args, options=options, **kw)
            return factory(args[0], options, *args[2:], **kw)

        make.options = cls  # type: ignore[attr-defined]
        return make

    return wrap


def declared_options(factory: Any) -> list[dict[str, Any]] | None:
    """What :func:`describe_options` says of a factory's declared options (``None``: undeclared)."""
    cls = getattr(factory, "options", None)
    classes = cls if isinstance(cls, tuple) else (cls,)
    if cls is None or not all(isinstance(c, type) and dataclasses.is_dataclass(c) for c in classes):
        return None  # undeclared (an ``options`` attribute that is not a declaration does not count)
    return describe_options(cls)
