"""Command-line options made from config dataclasses, so each default and its help text
have one home: the config field and the docstring beneath it (CleanRL's ``Args`` idea).

Written here rather than taken from tyro or simple-parsing: the `dexfruit` command keeps
its argparse sub-commands, its lazy imports (``dexfruit --help`` must not load torch or
MuJoCo) and its established flag names (``--gripper-pauses`` for ``gripper_pause_rate``);
those libraries build a whole parser per dataclass with nested ``--rollout.fruit`` names.
This module imports nothing of the project and nothing outside the standard library.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import textwrap
import types
import typing
from typing import Any


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of dataclass ``cls``, on one line."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
        for node, after in zip(body, body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _value_type(hint: Any) -> tuple[Any, bool, bool, tuple | None]:
    """(element type, optional, sequence, choices) of a field's annotation: sequence is True
    for ``tuple[X, ...]``, the length for ``tuple[X, X, X]``; a ``Literal`` gives its values
    as the choices."""
    optional = False
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        if len(args) != 1:
            raise TypeError(f"cannot make an option of the union {hint}")
        hint = args[0]
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0], optional, True, None
        if len(set(args)) != 1:
            raise TypeError(f"only tuple[X, ...] and tuple[X, X] fields become options: {hint}")
        return args[0], optional, len(args), None
    if typing.get_origin(hint) is typing.Literal:
        values = typing.get_args(hint)
        return type(values[0]), optional, False, values
    return hint, optional, False, None


def add_field(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    config: Any,
    name: str,
    flag: str | None = None,
    *,
    doc_from: type | None = None,
    note: str = "",
    **kwargs: Any,
) -> argparse.Action:
    """Add ``--name`` (or ``flag``) for field ``name`` of ``config``, a dataclass instance
    or class: its default, type and help come from the field.

    ``doc_from`` names another dataclass whose field of the same name documents it (the
    world's options are `WorldConfig`'s); ``note`` is appended to the help; ``kwargs`` go to
    ``add_argument`` and win (``choices``, ``metavar``, ``required``, ``action``...).
    A ``default=None`` in ``kwargs`` means "the config decides" (e.g. a profile's value).
    """
    cls = config if isinstance(config, type) else type(config)
    field = {f.name: f for f in dataclasses.fields(cls)}[name]
    if isinstance(config, type):
        default = (
            field.default_factory()
            if field.default_factory is not dataclasses.MISSING
            else field.default
        )
    else:
        default = getattr(config, name)
    hint = typing.get_type_hints(cls)[name]
    value_type, optional, sequence, choices = _value_type(hint)
    doc = field_docs(doc_from or cls).get(name, "")
    options: dict[str, Any] = {"dest": name} | ({"choices": choices} if choices else {})
    if value_type is bool and not sequence:
        if default is True or optional:
            options["action"] = argparse.BooleanOptionalAction
        else:
            options["action"] = "store_true"
        options["default"] = default
    else:
        options["type"] = value_type
        options["default"] = default
        if sequence:
            options["nargs"] = "+" if sequence is True else sequence
            options["default"] = None if not default else list(default)
    options.update(kwargs)
    shown = options["default"]
    text = " ".join(part for part in (doc.replace("%", "%%"), note) if part)
    if not (shown is None or shown is False or shown == ()) and not kwargs.get("required"):
        text += " (default: %(default)s)"
    options["help"] = options.get("help", text)
    return parser.add_argument(flag or "--" + name.replace("_", "-"), **options)


def add_fields(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    config: Any,
    names: typing.Iterable[str],
    **kwargs: Any,
) -> None:
    """`add_field` for each of ``names``, all with the same ``kwargs`` (e.g. ``doc_from``)."""
    for name in names:
        add_field(parser, config, name, **kwargs)


def fields_from_args(cls: type, args: argparse.Namespace) -> dict[str, Any]:
    """The fields of dataclass ``cls`` that ``args`` holds a value for (None: unset, so the
    config's own default applies), lists turned into tuples; ready for ``cls(**...)`` or
    ``dataclasses.replace``."""
    values = {}
    for field in dataclasses.fields(cls):
        value = getattr(args, field.name, None)
        if value is not None:
            values[field.name] = tuple(value) if isinstance(value, list) else value
    return values
