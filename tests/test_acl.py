"""The access-control rules generated from fleet.keys and a manifest (no router: data).

Every key of :class:`fleet.keys.Keys` has a rule of its own (not only the readers'
``cobra/<fleet>/**``), a renamed key renames the rules, and each identity (certificate
CN) may exactly what ``fleet/acl.py`` says, checked with a small evaluator of Zenoh's
rules. ``tests/test_secure_acl.py`` checks the same against a real router.
"""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import pytest
import zenoh

from fleet import acl
from fleet.keys import ANY, Keys

M = acl.Manifest(fleet="demo", robots=["r1", "r2"], operators=["alice", "bob"])
K = Keys("demo")


def every_key(keys: Keys) -> dict[str, str]:
    """Every key expression ``Keys`` makes, by member name (names and ids: ``*``)."""
    out = {}
    for name, member in vars(Keys).items():
        if name.startswith("_") or isinstance(member, classmethod):
            continue
        if isinstance(member, property):
            out[name] = getattr(keys, name)
        elif inspect.isfunction(member):
            n = len(inspect.signature(member).parameters) - 1
            out[name] = getattr(keys, name)(*[ANY] * n)
    return out


def includes(pattern: str, key: str) -> bool:
    return zenoh.KeyExpr(pattern).includes(zenoh.KeyExpr(key))


def meets(pattern: str, key: str) -> bool:
    return zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key))


def test_every_key_of_fleet_keys_has_its_own_rule() -> None:
    keys = every_key(K)
    assert len(keys) >= 25 and "task" in keys and "roster_by" in keys  # the walk finds them
    specific = [
        e for r in acl.rules(M) for e in r["key_exprs"] if e not in (f"{K.root}/**", "cobra/**")
    ]
    # per-identity rules name concrete robots and operators: they meet the patterns
    missing = [n for n, key in keys.items() if not any(meets(e, key) for e in specific)]
    assert missing == [], f"keys of fleet.keys no access-control rule names: {missing}"


def test_a_key_renamed_in_fleet_keys_is_renamed_in_the_rules(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    before = acl.access_control(M)
    monkeypatch.setattr(
        Keys, "task", lambda self, robot, by=ANY: f"{self.root}/robots/{robot}/order/{by}"
    )
    after = acl.access_control(M)
    assert after != before
    exprs = {e for r in after["rules"] for e in r["key_exprs"]}
    assert "cobra/demo/robots/*/order/alice" in exprs
    assert not [e for e in exprs if "/task/" in e]


def test_rules_policies_and_subjects_fit_together() -> None:
    block = acl.access_control(M)
    ids = [r["id"] for r in block["rules"]]
    assert len(ids) == len(set(ids))
    used = {rid for p in block["policies"] for rid in p["rules"]}
    assert used == set(ids)  # every rule is someone's, every policy names real rules
    for r in block["rules"]:
        assert set(r["messages"]) <= set(acl.ALL_MESSAGES), r["id"]
        assert set(r["flows"]) <= {"ingress", "egress"}, r["id"]
    cns = [s["cert_common_names"][0] for s in block["subjects"]]
    assert sorted(cns) == sorted(M.identities())
    conf = zenoh.Config()  # Zenoh itself accepts the block
    conf.insert_json5("access_control", json.dumps(block))


def may(who: str, message: str, flow: str, key: str, manifest: acl.Manifest = M) -> bool:
    """Zenoh's decision for ``who`` sending (ingress) or receiving (egress) ``message``
    on ``key``: an explicit deny wins over an allow, which wins over the default deny."""
    block = acl.access_control(manifest)
    mine = {rid for p in block["policies"] if f"cn-{who}" in p["subjects"] for rid in p["rules"]}
    hits = [
        r
        for r in block["rules"]
        if r["id"] in mine
        and message in r["messages"]
        and flow in r["flows"]
        and any(includes(e, key) for e in r["key_exprs"])
    ]
    return bool(hits) and all(r["permission"] == "allow" for r in hits)


EVERYONE = ("r1", "r2", "alice", "bob", "world", "monitor", "viewer")


def senders(message: str, key: str) -> set[str]:
    return {who for who in EVERYONE if may(who, message, "ingress", key)}


def test_each_robot_writes_only_its_own_keys() -> None:
    for key in (
        K.trajectory("r1"),
        K.events("r1") + "/@adv/pub/x",
        K.token_broadcast("r1"),
        K.token_log_of("r1"),
    ):
        assert "r1" in senders("put", key) and "r2" not in senders("put", key), key
    assert senders("put", K.trajectory("r1")) == {"r1"}
    assert senders("put", K.events("r1")) == {"r1", "world"}  # the world: delayed/resumed
    assert senders("query", K.token_query("r2", "r1")) == {"r1"}  # a token query from r1
    assert senders("declare_queryable", K.token_query("r2", "r1")) == {"r2"}
    assert senders("reply", K.token_query("r2", "r1")) == {"r2"}
    for key in (K.task("r2", "alice"), K.status("r2")):
        assert senders("declare_queryable", key) == {"r2"}, key
        assert senders("reply", key) == {"r2"}, key
    assert senders("liveliness_token", K.alive("r2")) == {"r2"}
    assert senders("liveliness_token", K.incarnation("r2", "abc")) == {"r2"}


def test_operators_order_on_their_own_keys_only() -> None:
    for key in (K.roster_by("alice"), K.control_by("alice"), K.world_control_by("alice")):
        assert senders("put", key) == {"alice"}, key
    assert senders("put", K.task("r1", "alice")) == {"alice"}
    assert senders("query", K.task("r1", "alice")) == {"alice"}
    assert senders("put", K.task("r1", "bob")) == {"bob"}


def test_the_monitor_and_viewers_write_nothing_but_alerts() -> None:
    for key in every_key(K).values():
        for message in ("put", "delete", "declare_queryable", "liveliness_token", "reply"):
            assert not may("viewer", message, "ingress", key), (message, key)
            if not key.startswith(K.alerts):
                assert not may("monitor", message, "ingress", key), (message, key)
        assert may("viewer", "declare_subscriber", "ingress", key), key
    assert senders("put", K.alerts) == {"monitor"}
    assert not may("monitor", "query", "ingress", K.task("r1", "monitor"))


def test_the_world_writes_body_facts_only() -> None:
    allowed = {K.progress("r1"), K.poses, K.events("r1")}
    for key in every_key(K).values():
        if "*" not in key and key not in allowed:
            assert not may("world", "put", "ingress", key), key
    assert may("world", "put", "ingress", K.progress("r1"))


def test_everyone_reads_and_receives() -> None:
    for who in EVERYONE:
        assert may(who, "query", "ingress", K.status("r1")), who
        assert may(who, "put", "egress", K.trajectory("r2")), who
        assert may(who, "declare_liveliness_subscriber", "ingress", K.all_alive), who


def test_a_revoked_robot_may_do_nothing() -> None:
    after = acl.Manifest(fleet="demo", robots=["r1"], operators=["alice"])
    for key in every_key(K).values():
        for message in acl.ALL_MESSAGES:
            for flow in ("ingress", "egress"):
                assert not may("r2", message, flow, key, after), (message, flow, key)


def test_manifest_refuses_clashing_names(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="reserved"):
        acl.Manifest(fleet="demo", robots=["r1", "monitor"])
    with pytest.raises(ValueError, match="twice"):
        acl.Manifest(fleet="demo", robots=["r1"], operators=["r1"])
    with pytest.raises(FileNotFoundError, match="secure init"):
        acl.Manifest.load(tmp_path)
    M.save(tmp_path)
    assert acl.Manifest.load(tmp_path) == M


def test_client_settings_need_the_certificate(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"ca\.crt"):
        acl.client_settings("viewer", tmp_path)
    assert acl.tls_endpoint("tcp/h:7447") == "tls/h:7447"
    assert acl.tls_endpoint("tls/h:7447") == "tls/h:7447"
