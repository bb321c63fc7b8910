"""The access-control rules generated from fleet.keys (no router: the rules as data).

Every key of :class:`fleet.keys.Keys` has a rule of its own (not only the readers'
``cobra/**``), a renamed key renames the rules, the identities may exactly what
``fleet/acl.py`` says (checked with a small evaluator of Zenoh's rules), and the JSON5
files of ``deploy/secure`` are the generator's current output.
"""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import pytest
import zenoh

from fleet import acl
from fleet.keys import ANY, ROOT, Keys


def every_key(keys: Keys) -> dict[str, str]:
    """Every key expression ``Keys`` makes, by member name (robots and tasks: ``*``)."""
    out = {}
    for name, member in vars(Keys).items():
        if name.startswith("_") or isinstance(member, classmethod):
            continue
        if isinstance(member, property):
            out[name] = getattr(keys, name)
        elif inspect.isfunction(member):
            out[name] = getattr(keys, name)(ANY)
    return out


def includes(pattern: str, key: str) -> bool:
    return zenoh.KeyExpr(pattern).includes(zenoh.KeyExpr(key))


def test_every_key_of_fleet_keys_has_its_own_rule() -> None:
    keys = every_key(Keys.every_fleet())
    assert len(keys) >= 20 and "task" in keys and "roster" in keys  # the walk finds them
    specific = [e for r in acl.rules() for e in r["key_exprs"] if e != f"{ROOT}/**"]
    missing = [n for n, key in keys.items() if not any(includes(e, key) for e in specific)]
    assert missing == [], f"keys of fleet.keys no access-control rule names: {missing}"


def test_a_key_renamed_in_fleet_keys_is_renamed_in_the_rules(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    before = acl.access_control()
    monkeypatch.setattr(Keys, "task", lambda self, robot: f"{self.root}/robots/{robot}/order")
    after = acl.access_control()
    assert after != before
    exprs = {e for r in after["rules"] for e in r["key_exprs"]}
    assert "cobra/*/robots/*/order" in exprs and "cobra/*/robots/*/task" not in exprs
    # a key added to Keys without a rule is found by the coverage test's walk
    monkeypatch.setattr(Keys, "shiny", property(lambda self: f"{self.root}/shiny"), raising=False)
    assert every_key(Keys.every_fleet())["shiny"] == "cobra/*/shiny"


def test_rules_policies_and_subjects_fit_together() -> None:
    block = acl.access_control()
    ids = [r["id"] for r in block["rules"]]
    assert len(ids) == len(set(ids))
    used = {rid for p in block["policies"] for rid in p["rules"]}
    assert used == set(ids)  # every rule is someone's, every policy names real rules
    for r in block["rules"]:
        assert set(r["messages"]) <= set(acl.ALL_MESSAGES), r["id"]
        assert set(r.get("flows", ["ingress"])) <= {"ingress", "egress"}, r["id"]
    assert {s["usernames"][0] for s in block["subjects"]} == set(acl.ROLES)
    conf = zenoh.Config()  # Zenoh itself accepts the block
    conf.insert_json5("access_control", json.dumps(block))


def may(role: str, message: str, flow: str, key: str) -> bool:
    """Zenoh's decision for ``role`` sending (ingress) or receiving (egress) ``message``
    on ``key``: an explicit deny wins over an allow, which wins over the default deny."""
    block = acl.access_control()
    mine = {rid for p in block["policies"] if f"{role}s" in p["subjects"] for rid in p["rules"]}
    hits = [
        r
        for r in block["rules"]
        if r["id"] in mine
        and message in r["messages"]
        and flow in r.get("flows", ["ingress", "egress"])
        and any(includes(e, key) for e in r["key_exprs"])
    ]
    return bool(hits) and all(r["permission"] == "allow" for r in hits)


K = Keys("demo")
READERS = ("operator", "monitor", "viewer")


def senders(message: str, key: str) -> set[str]:
    return {role for role in acl.ROLES if may(role, message, "ingress", key)}


def test_who_may_send_what() -> None:
    assert senders("put", K.task("r1")) == {"operator"}
    assert senders("query", K.task("r1")) == {"operator"}
    assert senders("declare_queryable", K.task("r1")) == {"agent"}
    assert senders("put", K.roster) == {"operator"}
    for key in (K.token_request, K.token_query("r1"), K.token_log):
        assert senders("put", key) == senders("query", key) == {"agent"}, key
        assert senders("declare_queryable", key) == {"agent"}, key
    assert senders("liveliness_token", K.alive("r1")) == {"agent"}
    for key in (K.trajectory("r1"), K.status("r1"), K.progress("r1"), K.poses):
        assert senders("put", key) == {"agent"}, key
    assert senders("put", K.events("r1")) == {"agent", "monitor"}
    assert senders("put", K.alerts) == {"monitor"}
    assert senders("put", K.control) == {"operator", "monitor"}
    assert senders("put", K.world_control) == {"operator", "monitor"}
    assert senders("query", K.status("r1")) == {"agent", *READERS}
    assert senders("query", K.task_status("t1")) == {"agent", *READERS}
    assert senders("declare_queryable", K.task_status("t1")) == {"agent"}
    assert senders("put", "cobra/demo/robots/r1/events/@adv/x/y") == {"agent"}  # heartbeat


def test_viewers_only_read() -> None:
    for key in every_key(K).values():
        for message in ("put", "delete", "declare_queryable", "liveliness_token"):
            assert not may("viewer", message, "ingress", key), (message, key)
        assert may("viewer", "declare_subscriber", "ingress", key), key
    assert may("viewer", "put", "egress", K.events("r1"))  # it receives what it subscribed
    assert not may("viewer", "query", "ingress", K.task("r1"))  # a query would inject a task


def test_agents_receive_tasks_and_roster_changes_but_readers_get_no_task_query() -> None:
    assert may("agent", "put", "egress", K.task("r1"))
    assert may("agent", "query", "egress", K.task("r1"))
    assert may("agent", "put", "egress", K.roster)
    assert may("agent", "put", "egress", K.world_control)
    assert may("operator", "reply", "egress", K.task("r1"))
    for role in ("monitor", "viewer"):
        assert not may(role, "query", "egress", K.task("r1")), role


def test_the_files_of_deploy_secure_are_the_generated_ones() -> None:
    from deploy.secure import HERE, files

    for name, text in files().items():
        assert (HERE / name).read_text() == text, f"{name} is stale: python -m deploy.secure"
    assert {p.name for p in HERE.glob("*.json5")} == set(files())


def test_client_settings_refuse_an_unknown_role(tmp_path: Path) -> None:
    assert acl.client_settings("viewer", "pw")["transport/auth/usrpwd/user"] == "viewer"
    with pytest.raises(ValueError, match="unknown role"):
        acl.client_settings("mallory", "pw")
    acl.make_credentials(tmp_path, roles=("agent",))
    assert set(acl.read_credentials(tmp_path)) == {"agent"}
    with pytest.raises(KeyError, match="viewer"):
        acl.client_credentials("viewer", tmp_path)
