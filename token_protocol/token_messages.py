"""Wire messages of the distributed token, and their msgpack envelope.

Every message is a frozen pydantic v2 model that forbids unknown fields:

============== ============================================================ ================
message        meaning                                                      travels as
============== ============================================================ ================
TokenRequest   ``robot`` (incarnation ``inc``) wants the token              broadcast
Token          the replicated state: Φ (``phi``: robot -> ``[[t, x, y]..]``) inside others
               FIFO ``queue``, ``served`` req ids, ``members``, ``acceptors``
               version ``(ballot, seq)``
Accept         phase 2: store this token (``next``: the reserved ballot of  query
               the next holder)
Accepted       an acceptor's answer to an Accept                            query reply
Prepare        phase 1: promise this ballot                                 query
Promise        an acceptor's answer to a Prepare, with what it stored       query reply
Handover       the token given to ``token.holder`` under its reserved ballot query
HandoverAck    the recipient's answer                                       query reply
TokenSeen      beacon and heartbeat of the holder                           broadcast
RosterChange   the operator adds or removes a member                        broadcast
============== ============================================================ ================

The protocol (Paxos with a moving proposer): ``docs/PROTOCOL.md``.

Φ is opaque to the protocol except that each trajectory is a non-empty list of finite
``[t, x, y]`` triples (needed for compaction). ``served[robot]`` is the ``req_id`` of that
robot's last granted request, so repeated or delayed copies of an old request are ignored.

:func:`encode` packs ``{"type": <class name>, "body": <fields>}`` with msgpack. In a
``Token`` (also inside a ``Handover``, an ``Accept`` or a ``Promise``) each Φ entry
travels as raw bytes, little-endian float64 ``t, x, y`` per knot (24 bytes a knot), not
as nested lists: a 50-robot token then decodes several times faster. Lists are still accepted there.
:func:`decode` validates strictly (no type coercion) and raises :class:`ProtocolError`
with a one-line reason on anything else: bytes that are not msgpack, a wrong envelope,
an unknown type, a field of the wrong type, or more than :data:`MAX_MESSAGE_BYTES`.
"""

from __future__ import annotations

from typing import Annotated, Any, Final, Literal, TypeAlias, cast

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


class ProtocolError(ValueError):
    """A message could not be decoded or encoded; ``str(err)`` is a one-line reason."""


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Ballot(_Message):
    """A Paxos ballot: ``(n, robot, inc)``, compared as that tuple (:attr:`key`).

    ``robot`` is the only node that may propose under it, in its incarnation ``inc``
    (a restarted robot has a new one, so it never proposes again under a ballot it used
    before the restart). Genesis is ``(0, <genesis robot>, inc)``.
    """

    n: int = Field(ge=0)
    robot: RobotId
    inc: int = Field(ge=0)

    @property
    def key(self) -> tuple[int, str, int]:
        """The comparison key."""
        return (self.n, self.robot, self.inc)


ZERO: Final = Ballot(n=0, robot="~", inc=0)
"""Below every real ballot of a robot named with letters or digits (``~`` sorts last, but
``n`` = 0 with ``inc`` = 0 is never used by a proposer)."""


class TokenRequest(_Message):
    """``robot`` (incarnation ``inc``) asks for the token (broadcast; repeated while it
    waits)."""

    robot: RobotId
    inc: int = Field(ge=0)
    req_id: int = Field(ge=0)
    t: Time
    epoch: int = Field(default=0, ge=0)


class Token(_Message):
    """The replicated state: Φ, the FIFO of waiting robots, the roster and acceptors.

    ``(ballot, seq)`` is its version. ``epoch`` counts the elections in its history and
    ``origin`` names the robot that won the last one (``""``: genesis); the monitor
    judges holding intervals per lineage ``(epoch, origin)``. ``holder`` is the proposer
    of ``ballot``.
    """

    ballot: Ballot
    seq: int = Field(ge=0)
    epoch: int = Field(default=0, ge=0)
    origin: Annotated[str, Field(max_length=128)] = ""
    phi: Phi = Field(default_factory=dict)
    queue: list[RobotId] = Field(default_factory=list)
    holder: RobotId
    t: Time
    served: dict[RobotId, int] = Field(default_factory=dict)
    incs: dict[RobotId, int] = Field(default_factory=dict)
    members: list[RobotId] = Field(default_factory=list)
    acceptors: list[RobotId] = Field(default_factory=list)
    roster_done: list[str] = Field(default_factory=list)

    @model_validator(mode="after")
    def _queue_ok(self) -> Token:
        if len(set(self.queue)) != len(self.queue):
            raise ValueError("token queue has duplicate robots")
        if self.holder in self.queue:
            raise ValueError("token queue contains its holder")
        if not set(self.acceptors) <= set(self.members):
            raise ValueError("token acceptors are not all members")
        return self

    @property
    def version(self) -> tuple[tuple[int, str, int], int]:
        """``(ballot key, seq)``: versions are compared as this tuple."""
        return (self.ballot.key, self.seq)


class Accept(_Message):
    """Phase 2: ``token.ballot.robot`` asks an acceptor to store ``token``.

    ``next`` reserves the ballot of the next holder (a handover); ``prior`` is the
    acceptor set of the state this one extends (a proposal that changes the acceptors
    needs a majority of both).
    """

    token: Token
    next: Ballot | None = None
    prior: list[RobotId] = Field(default_factory=list)


class Accepted(_Message):
    """An acceptor's answer to an :class:`Accept` of version ``(ballot, seq)``: ``ok``, or
    refused because it promised ``promised``."""

    acceptor: RobotId
    ballot: Ballot
    seq: int = Field(ge=0)
    ok: bool
    promised: Ballot


class Prepare(_Message):
    """Phase 1: ``ballot.robot`` asks an acceptor to promise ``ballot``."""

    ballot: Ballot
    t: Time


class Promise(_Message):
    """An acceptor's answer to a :class:`Prepare`: ``ok`` (it promised ``ballot``), else
    refused because it promised ``promised``; ``accepted`` is what it stored last."""

    acceptor: RobotId
    ballot: Ballot
    ok: bool
    promised: Ballot
    accepted: Accept | None = None
    reason: str | None = Field(default=None, max_length=200)


class Handover(_Message):
    """``sender`` gives ``token`` to ``token.holder``; its ballot was reserved by a chosen
    proposal, so the recipient may propose under it at once."""

    token: Token
    sender: RobotId
    sent_at: Time

    @model_validator(mode="after")
    def _sane(self) -> Handover:
        if self.sender == self.token.holder:
            raise ValueError("handover to its own sender")
        if self.token.ballot.robot != self.token.holder:
            raise ValueError("handover ballot is not the recipient's")
        return self


class HandoverAck(_Message):
    """``robot``'s answer to the handover of ``(ballot, seq)``; a refusal has a reason."""

    robot: RobotId
    ballot: Ballot
    seq: int = Field(ge=0)
    accepted: bool
    reason: str | None = Field(default=None, max_length=200)

    @model_validator(mode="after")
    def _reason(self) -> HandoverAck:
        if not self.accepted and not self.reason:
            raise ValueError("a refusal needs a reason")
        return self


class TokenSeen(_Message):
    """Beacon and heartbeat: ``holder`` holds version ``(ballot, seq)`` (epoch ``epoch``)."""

    holder: RobotId
    ballot: Ballot
    seq: int = Field(ge=0)
    epoch: int = Field(default=0, ge=0)
    t: Time
    acceptors: list[RobotId] = Field(default_factory=list)
    """The holder's acceptor set: a robot that never saw the token learns it here."""


class RosterChange(_Message):
    """The operator adds or removes one member (``change_id`` names the change)."""

    op: Literal["add", "remove"]
    robot: RobotId
    change_id: Annotated[str, Field(min_length=1, max_length=64)]
    t: Time
    at: Annotated[list[Time], Field(min_length=2, max_length=2)] | None = None
    """Where an added robot stands (m): Φ reserves it there until it joins."""


Message: TypeAlias = (
    TokenRequest
    | Token
    | Accept
    | Accepted
    | Prepare
    | Promise
    | Handover
    | HandoverAck
    | TokenSeen
    | RosterChange
)
BroadcastMessage: TypeAlias = TokenRequest | TokenSeen | RosterChange
"""Messages that travel by broadcast (pub/sub)."""
DirectMessage: TypeAlias = Accept | Prepare | Handover
"""Messages sent as a query to one robot; the answers are :data:`ReplyMessage`."""
ReplyMessage: TypeAlias = Accepted | Promise | HandoverAck
_TYPES: Final[dict[str, type[_Message]]] = {
    cls.__name__: cls
    for cls in (
        TokenRequest,
        Token,
        Accept,
        Accepted,
        Prepare,
        Promise,
        Handover,
        HandoverAck,
        TokenSeen,
        RosterChange,
    )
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


_TOKEN_PATH: Final[dict[str, tuple[str, ...]]] = {
    "Token": (),
    "Handover": ("token",),
    "Accept": ("token",),
    "Promise": ("accepted", "token"),
}
"""Where a message carries a :class:`Token` (whose Φ travels as packed bytes)."""


def _nest(path: tuple[str, ...], leaf: Any) -> Any:
    for name in reversed(path):
        leaf = {name: leaf}
    return leaf


def _body(msg: Message) -> dict[str, Any]:
    path = _TOKEN_PATH.get(type(msg).__name__)
    if path is None:
        return msg.model_dump(mode="python")
    tok: Any = msg
    for name in path:
        tok = getattr(tok, name, None)
    if tok is None:
        return msg.model_dump(mode="python")
    body = msg.model_dump(mode="python", exclude=_nest(path, {"phi"}) if path else {"phi"})
    inner = body
    for name in path:
        inner = inner[name]
    inner["phi"] = _phi_to_wire(tok.phi)
    return body


def _with_phi(msg: Any, path: tuple[str, ...], phi: Phi) -> Any:
    if not path:
        return msg.model_copy(update={"phi": phi})
    inner = getattr(msg, path[0])
    return msg.model_copy(update={path[0]: _with_phi(inner, path[1:], phi)})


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


def _pop_phi(body: dict[str, Any], path: tuple[str, ...]) -> tuple[dict[str, Any], Any]:
    """``body`` without the Φ at ``path`` (copied on the way down), and that Φ."""
    if not path:
        if "phi" not in body:
            return body, None
        rest = dict(body)
        return rest, rest.pop("phi")
    inner = body.get(path[0])
    if not isinstance(inner, dict):
        return body, None
    new_inner, raw = _pop_phi(inner, path[1:])
    return {**body, path[0]: new_inner}, raw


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
    path = _TOKEN_PATH.get(name)
    raw = None
    if path is not None:
        body, raw = _pop_phi(body, path)
    try:
        msg = cls.model_validate(body, strict=True)
    except ValidationError as exc:
        raise ProtocolError(f"bad {name}: {_one_line(exc)}") from None
    if raw is not None and path is not None:
        msg = _with_phi(msg, path, _phi_from_wire(raw))
    return cast(Message, msg)
