"""Command lines generated from a component's pydantic config (defaults defined once).

:func:`add_model_args` adds one ``--flag`` per field of the model (``some_field`` →
``--some-field``), with the field's description as help and its default shown;
:func:`model_from_args` builds the config back, a validation error becoming one line.
"""

from __future__ import annotations

import argparse
import sys
import types
import typing
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from pydantic_core import PydanticUndefined

M = TypeVar("M", bound=BaseModel)


class ConfigError(ValueError):
    """A setting out of range or of the wrong type (one line)."""


def _scalar(annotation: Any) -> tuple[Any, bool]:
    """The argparse type of a field and whether it is a list."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _scalar(args[0])
    if origin is list:
        return _scalar(typing.get_args(annotation)[0])[0], True
    return annotation, False


def add_model_args(
    parser: argparse.ArgumentParser, model: type[BaseModel], skip: tuple[str, ...] = ()
) -> None:
    """One flag per field of ``model`` (except ``skip``); required fields are required."""
    for name, f in model.model_fields.items():
        if name in skip:
            continue
        flag = "--" + name.replace("_", "-")
        kind, many = _scalar(f.annotation)
        default = f.get_default(call_default_factory=True)
        text = f.description or ""
        if default is not None and default is not PydanticUndefined and kind is not bool:
            text = f"{text} (default {default})" if text else f"default {default}"
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, help=text)
        elif many:
            parser.add_argument(flag, type=kind, action="append", help=text + " (repeatable)")
        else:
            parser.add_argument(flag, type=kind, required=f.is_required(), help=text)
        parser.set_defaults(**{name: None})


def model_from_args(model: type[M], ns: argparse.Namespace, **given: Any) -> M:
    """``model`` from parsed flags (flags not given keep the model's defaults)."""
    values = {k: v for k in model.model_fields if (v := getattr(ns, k, None)) is not None}
    values.update({k: v for k, v in given.items() if v is not None})
    for name in ("connect", "listen"):  # one line, not Zenoh's parse error later
        value = values.get(name)
        for endpoint in [value] if isinstance(value, str) else value or []:
            from fleet.bus import check_endpoint

            try:
                check_endpoint(endpoint)
            except ValueError as exc:
                raise ConfigError(f"--{name}: {exc}") from None
    try:
        return model.model_validate(values)
    except ValidationError as exc:
        e = exc.errors()[0]
        where = "--" + ".".join(map(str, e["loc"])).replace("_", "-")
        raise ConfigError(f"{where}: {e['msg']}") from None


def config_or_exit(model: type[M], prog: str, doc: str | None, argv: list[str] | None) -> M | None:
    """Parse ``argv`` into ``model`` for the program ``prog``; a bad setting is printed as
    one line (``prog: error: ...``) and gives None."""
    p = argparse.ArgumentParser(prog=f"python -m {prog}", description=doc)
    add_model_args(p, model)
    try:
        return model_from_args(model, p.parse_args(argv))
    except ConfigError as exc:
        print(f"{prog.rsplit('.', 1)[-1]}: error: {exc}", file=sys.stderr)
        return None
