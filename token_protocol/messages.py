"""Wire messages of the distributed token, and their msgpack envelope.

Every message is a frozen pydantic v2 model that forbids unknown fields:

============== ============================================================ ================
message        meaning                                                      travels as
============== ============================================================ ================
TokenRequest   ``robot`` wants the token (``req_id`` grows per robot)       broadcast
Token          Φ (``phi``: robot -> ``[[t, x, y], ...]``), FIFO ``queue``,  inside Handover
               ``holder``, version ``(epoch, seq)``, ``served`` req ids
Handover       the token offered to ``token.holder``; refused after         query
               ``take_by``
HandoverAck    the recipient's answer for version ``(epoch, seq)``          query reply
TokenSeen      beacon: ``holder`` accepted version ``(epoch, seq)``         broadcast
Snapshot       ``robot`` declares a lineage dead; what it knows of Φ        broadcast
Regenerated    a new lineage ``(epoch, origin)`` with its Φ                 broadcast
============== ============================================================ ================

A *lineage* ``(epoch, origin)`` names the tokens descending from one creation: genesis is
``(0, "")``, a regeneration by robot ``g`` is ``(epoch, g)``. Lineages are compared as
tuples (newer is larger), so two regenerations of the same epoch are ordered by origin.

Φ is opaque to the protocol except that each trajectory is a non-empty list of finite
``[t, x, y]`` triples (needed for compaction). ``served[robot]`` is the ``req_id`` of that
robot's last granted request, so repeated or delayed copies of an old request are ignored.

:func:`encode` packs ``{"type": <class name>, "body": <fields>}`` with msgpack. In a
``Token`` (also inside a ``Handover``) each Φ entry travels as raw bytes, little-endian
float64 ``t, x, y`` per knot (24 bytes a knot), not as nested lists: a 50-robot token
then decodes several times faster. Lists are still accepted there.
:func:`decode` validates strictly (no type coercion) and raises :class:`ProtocolError`
with a one-line reason on anything else: bytes that are not msgpack, a wrong envelope,
an unknown type, a field of the wrong type, or more than :data:`MAX_MESSAGE_BYTES`.
"""

from __future__ import annotations

from typing import Annotated, Any, Final, TypeAlias, cast

import msgpack
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

MAX_MESSAGE_BYTES: Final = 1 << 20
"""Largest accepted encoded message (1 MiB), on both encode and decode."""

RobotId = Annotated[str, Field(min_length=1, max_length=128)]
Time = Annotated[float, Field(allow_inf_nan=False)]
Knot = Annotated[list[Time], Field(min_length=3, max_length=3)]
WireTrajectory = Annotated[list[Knot], Field(min_length=1)]
"""A trajectory in wire form: ``[[t, x, y], ...]``, at least one knot."""
Phi = dict[RobotId, WireTrajectory]
"""Every robot's current trajectory, by robot id."""
Version = tuple[int, int]
"""``(epoch, seq)`` of a token; compared lexicographically (newer is larger)."""


class ProtocolError(ValueError):
    """A message could not be decoded or encoded; ``str(err)`` is a one-line reason."""


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TokenRequest(_Message):
    """``robot`` asks for the token (broadcast; repeated while it waits)."""

    robot: RobotId
    epoch: int = Field(ge=0)
    req_id: int = Field(ge=0)
    t: Time


Origin = Annotated[str, Field(max_length=128)]
"""The robot that regenerated a lineage; ``""`` for genesis."""


class Token(_Message):
    """The token: Φ, the FIFO of waiting robots, the holder it is meant for, its version."""

    epoch: int = Field(ge=0)
    seq: int = Field(ge=0)
    phi: Phi = Field(default_factory=dict)
    queue: list[RobotId] = Field(default_factory=list)
    holder: RobotId
    t: Time
    served: dict[RobotId, int] = Field(default_factory=dict)
    origin: Origin = ""

    @model_validator(mode="after")
    def _queue_ok(self) -> Token:
        if len(set(self.queue)) != len(self.queue):
            raise ValueError("token queue has duplicate robots")
        if self.holder in self.queue:
            raise ValueError("token queue contains its holder")
        return self

    @property
    def version(self) -> Version:
        """``(epoch, seq)``."""
        return (self.epoch, self.seq)


class Handover(_Message):
    """``sender`` offers ``token`` to ``token.holder``, who must take it by ``take_by``."""

    token: Token
    sender: RobotId
    sent_at: Time
    take_by: Time

    @model_validator(mode="after")
    def _sane(self) -> Handover:
        if self.take_by < self.sent_at:
            raise ValueError("take_by is before sent_at")
        if self.sender == self.token.holder:
            raise ValueError("handover to its own sender")
        return self


class HandoverAck(_Message):
    """``robot``'s answer to the handover of version ``(epoch, seq)``.

    The answer is a function of the version: a recipient repeats the same decision for
    every copy and retry of that version. A refusal always carries a ``reason``.
    """

    robot: RobotId
    epoch: int = Field(ge=0)
    seq: int = Field(ge=0)
    accepted: bool
    reason: str | None = Field(default=None, max_length=200)

    @model_validator(mode="after")
    def _reason(self) -> HandoverAck:
        if not self.accepted and not self.reason:
            raise ValueError("a refusal needs a reason")
        return self


class TokenSeen(_Message):
    """Beacon: ``holder`` accepted version ``(epoch, seq)`` of lineage ``(epoch, origin)``."""

    holder: RobotId
    epoch: int = Field(ge=0)
    origin: Origin = ""
    seq: int = Field(ge=0)
    t: Time


class Entry(_Message):
    """One robot's trajectory as a node knows it, tagged with the version that carried it."""

    knots: WireTrajectory
    epoch: int = Field(ge=0)
    origin: Origin = ""
    seq: int = Field(ge=0)


class Snapshot(_Message):
    """``robot`` declares lineage ``(epoch, origin)`` dead and reports what it knows.

    ``entries[robot]`` (its own, if present) is the trajectory it is committed to follow;
    the other entries are the newest it has seen. ``held_seq``, ``queue`` and ``served``
    describe the token of that lineage it dropped, if any; ``waiting`` its pending request.
    """

    robot: RobotId
    epoch: int = Field(ge=0)
    origin: Origin = ""
    entries: dict[RobotId, Entry] = Field(default_factory=dict)
    held_seq: int | None = Field(default=None, ge=0)
    queue: list[RobotId] = Field(default_factory=list)
    served: dict[RobotId, int] = Field(default_factory=dict)
    waiting: TokenRequest | None = None
    t: Time


class Regenerated(_Message):
    """``origin`` created lineage ``(epoch, origin)``; ``phi`` is its Φ at creation."""

    epoch: int = Field(ge=1)
    origin: RobotId
    phi: Phi = Field(default_factory=dict)
    t: Time


Message: TypeAlias = (
    TokenRequest | Token | Handover | HandoverAck | TokenSeen | Snapshot | Regenerated
)
BroadcastMessage: TypeAlias = TokenRequest | TokenSeen | Snapshot | Regenerated
"""Messages that travel by broadcast (pub/sub)."""
_TYPES: Final[dict[str, type[_Message]]] = {
    cls.__name__: cls
    for cls in (TokenRequest, Token, Handover, HandoverAck, TokenSeen, Snapshot, Regenerated)
}


_F8: Final = np.dtype("<f8")
_CACHE_MAX: Final = 512
"""Bound on the wire caches between two whole-Φ encodes or decodes (more than a 200-robot
token); each whole Φ packed or unpacked then resets both caches to its own entries, so a
long run does not keep every trajectory it ever saw (about 15 kB each)."""
_packed: dict[int, tuple[list[list[float]], bytes]] = {}
_unpacked: dict[bytes, list[list[float]]] = {}
_KNOTS: Final[TypeAdapter[list[list[float]]]] = TypeAdapter(WireTrajectory)
_KEY: Final[TypeAdapter[str]] = TypeAdapter(RobotId)


def pack_knots(knots: list[list[float]]) -> bytes:
    """One Φ entry as bytes (cached per list object: unchanged entries cost nothing)."""
    hit = _packed.get(id(knots))
    if hit is not None and hit[0] is knots:
        return hit[1]
    data = np.asarray(knots, dtype=_F8).tobytes()
    _remember(knots, data, decoded=False)
    return data


def _remember(knots: list[list[float]], data: bytes, decoded: bool = True) -> None:
    """Cache an entry for packing (by list object) and, if ``decoded``, for unpacking (by
    bytes); each cache is cleared when full."""
    if len(_packed) >= _CACHE_MAX:
        _packed.clear()
    _packed[id(knots)] = (knots, data)  # keeping ``knots`` keeps its id from being reused
    if decoded:
        if len(_unpacked) >= _CACHE_MAX:
            _unpacked.clear()
        _unpacked[data] = knots


def unpack_knots(data: object, where: str) -> list[list[float]]:
    """A Φ entry from the wire (bytes, or a list of knots); :class:`ProtocolError` if bad.

    Equal bytes give the same list object, so unchanged entries are not decoded again.
    """
    if not isinstance(data, bytes):
        try:
            return _KNOTS.validate_python(data, strict=True)
        except ValidationError as exc:
            raise ProtocolError(f"bad Token: {where}: {_one_line(exc)}") from None
    hit = _unpacked.get(data)
    if hit is not None:
        return hit
    if not data or len(data) % (3 * _F8.itemsize):
        raise ProtocolError(f"bad Token: {where}: {len(data)} bytes is no whole number of knots")
    arr = np.frombuffer(data, dtype=_F8).reshape(-1, 3)
    if not np.isfinite(arr).all():
        raise ProtocolError(f"bad Token: {where}: a knot is not finite")
    knots: list[list[float]] = arr.tolist()
    _remember(knots, data)
    return knots


def remember_knots(knots: list[list[float]]) -> None:
    """A Φ entry known from elsewhere (its owner's trajectory publication): a token that
    carries it later decodes it from the cache. Bounded like the caches (the next whole
    Φ keeps only its own entries)."""
    try:
        arr = np.asarray(knots, dtype=_F8)
    except (TypeError, ValueError):
        return
    if arr.ndim != 2 or arr.shape[1] != 3 or not len(arr) or not np.isfinite(arr).all():
        return  # only what ``unpack_knots`` would accept may be served from the cache
    data = arr.tobytes()
    if data not in _unpacked:
        _remember(knots, data)


def _retain(pairs: list[tuple[list[list[float]], bytes]]) -> None:
    """Keep only these (knots, bytes) entries in both caches: the live Φ."""
    _packed.clear()
    _unpacked.clear()
    for knots, data in pairs:
        _remember(knots, data)


def _phi_to_wire(phi: Phi) -> dict[str, bytes]:
    out = {robot: pack_knots(knots) for robot, knots in phi.items()}
    _retain([(knots, out[robot]) for robot, knots in phi.items()])
    return out


def _phi_from_wire(raw: object) -> Phi:
    if not isinstance(raw, dict):
        raise ProtocolError(f"bad Token: phi is a {type(raw).__name__}, expected a map")
    phi: Phi = {}
    for robot, knots in raw.items():
        try:
            key = _KEY.validate_python(robot, strict=True)
        except ValidationError as exc:
            raise ProtocolError(f"bad Token: phi key: {_one_line(exc)}") from None
        phi[key] = unpack_knots(knots, f"phi.{key:.40}")
    _retain([(phi[r], d) for r, d in raw.items() if isinstance(d, bytes)])
    return phi


def _body(msg: Message) -> dict[str, Any]:
    if isinstance(msg, Handover):
        body = msg.model_dump(mode="python", exclude={"token": {"phi"}})
        body["token"]["phi"] = _phi_to_wire(msg.token.phi)
        return body
    if isinstance(msg, Token):
        body = msg.model_dump(mode="python", exclude={"phi"})
        body["phi"] = _phi_to_wire(msg.phi)
        return body
    return msg.model_dump(mode="python")


def encode(msg: Message) -> bytes:
    """Pack ``msg`` as a msgpack envelope ``{"type": ..., "body": ...}``."""
    name = type(msg).__name__
    if _TYPES.get(name) is not type(msg):
        raise ProtocolError(f"cannot encode {name}: not a protocol message")
    data: bytes = msgpack.packb({"type": name, "body": _body(msg)})
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"{name} is {len(data)} bytes, over the {MAX_MESSAGE_BYTES} limit")
    return data


def _one_line(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "body"
    more = f" (+{err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{loc}: {first['msg']}{more}".replace("\n", " ")


def peek_type(data: bytes) -> str | None:
    """The envelope's ``type`` without decoding the body (None if it is not readable)."""
    u = msgpack.Unpacker()
    u.feed(data[:64])  # "type" is the first field: the name is within the first bytes
    try:
        if u.read_map_header() < 1 or u.unpack() != "type":
            return None
        name = u.unpack()
    except Exception:  # noqa: BLE001 - anything unreadable is simply "unknown"
        return None
    return name if isinstance(name, str) else None


def decode(data: bytes) -> Message:
    """Unpack and strictly validate one message; :class:`ProtocolError` on anything bad."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"expected bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message is {len(data)} bytes, over the {MAX_MESSAGE_BYTES} limit")
    try:
        env: Any = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"not a msgpack message ({type(exc).__name__})") from None
    if not isinstance(env, dict) or set(env) != {"type", "body"}:
        raise ProtocolError("not a protocol envelope: expected a map with 'type' and 'body'")
    name, body = env["type"], env["body"]
    cls = _TYPES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise ProtocolError(f"unknown message type {name!r:.60}")
    if not isinstance(body, dict):
        raise ProtocolError(f"{name} body is a {type(body).__name__}, expected a map")
    # Φ of a token is checked on its own (bytes or lists), then put into the validated model
    tok = body.get("token") if cls is Handover else body if cls is Token else None
    raw = None
    if isinstance(tok, dict) and "phi" in tok:
        tok = dict(tok)
        raw = tok.pop("phi")
        body = {**body, "token": tok} if cls is Handover else tok
    try:
        msg = cls.model_validate(body, strict=True)
    except ValidationError as exc:
        raise ProtocolError(f"bad {name}: {_one_line(exc)}") from None
    if raw is not None:
        phi = _phi_from_wire(raw)
        if isinstance(msg, Handover):
            msg = msg.model_copy(update={"token": msg.token.model_copy(update={"phi": phi})})
        elif isinstance(msg, Token):
            msg = msg.model_copy(update={"phi": phi})
    return cast(Message, msg)
