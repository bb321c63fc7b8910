"""msgpack/JSON encoding of the agents' messages (pydantic models on both sides)."""

from __future__ import annotations

from typing import TypeVar

import msgpack
from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)

#: the largest payload any component accepts
MAX_PAYLOAD = 64 * 1024


class WireError(ValueError):
    """A payload that cannot be decoded into the expected message (one-line reason)."""


def pack(msg: BaseModel) -> bytes:
    """msgpack bytes of a model."""
    data: bytes = msgpack.packb(msg.model_dump(mode="json"), use_bin_type=True)
    return data


def unpack(data: bytes, model: type[M], limit: int = MAX_PAYLOAD * 16) -> M:
    """Decode msgpack bytes into ``model``; :class:`WireError` on anything wrong."""
    if len(data) > limit:
        raise WireError(f"payload of {len(data)} bytes is larger than {limit}")
    try:
        raw = msgpack.unpackb(data, raw=False, strict_map_key=True)
        return model.model_validate(raw)
    except ValidationError as exc:
        e = exc.errors()[0]
        raise WireError(f"{'.'.join(map(str, e['loc'])) or model.__name__}: {e['msg']}") from None
    except Exception as exc:  # noqa: BLE001 - msgpack raises many types
        raise WireError(f"not msgpack: {type(exc).__name__}") from None


def to_json(msg: BaseModel) -> bytes:
    """JSON bytes of a model (for what people read)."""
    return msg.model_dump_json(exclude_none=True).encode()


def from_json(data: bytes, model: type[M], limit: int = MAX_PAYLOAD) -> M:
    """Decode JSON bytes into ``model``; :class:`WireError` with a one-line reason."""
    if len(data) > limit:
        raise WireError(f"payload of {len(data)} bytes is larger than {limit}")
    try:
        return model.model_validate_json(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        where = ".".join(map(str, e["loc"]))
        msg = e["msg"]
        if e["type"] == "json_invalid":
            return_msg = f"malformed JSON ({e.get('ctx', {}).get('error', msg)})"
            raise WireError(return_msg) from None
        raise WireError(f"{where + ': ' if where else ''}{msg}") from None
