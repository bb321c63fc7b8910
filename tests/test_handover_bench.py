"""``cobra bench handover``: the handover and the bare commit round run end to end."""

from __future__ import annotations

import asyncio

from evaluation.handover_bench import bench


def test_handover_and_bare_round_are_timed() -> None:
    """A router, the responder and three do-nothing acceptors: both figures come back,
    for the same Φ (the Accept is the token plus a few bytes)."""
    out = asyncio.run(bench(robots=4, knots=5, samples=10, port=0, acceptors=3, quorum=2))
    h, r = out["handover"], out["round"]
    assert 0 < h["p50_ms"] <= h["p99_ms"] and 0 < r["p50_ms"] <= r["p99_ms"]
    assert abs(r["bytes"] - h["bytes"]) < 200

