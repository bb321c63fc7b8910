"""The router's config: project defaults, link settings, --connect and --secure survive a
hand-written --config; what cannot be merged is refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deploy import router
from deploy.secure import make_credentials
from fleet.links import LEASE_MS, RETRY, RouterConfigError, router_config


def _get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def _file(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "router.json5"
    p.write_text(text)
    return p


def test_a_config_file_keeps_defaults_links_and_flags(tmp_path: Path) -> None:
    f = _file(
        tmp_path,
        '{ mode: "router", scouting: { multicast: { enabled: true } },'
        " transport: { shared_memory: { enabled: true } },"
        " timestamping: { enabled: { router: false } } }",
    )
    conf = router_config(["tcp/127.0.0.1:0"], ["tcp/10.0.0.2:7447"], 1500, config_file=f)
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "transport/shared_memory/enabled") is False
    assert _get(conf, "adminspace/enabled") is True
    assert _get(conf, "transport/link/tx/lease") == 1500
    assert _get(conf, "connect/endpoints") == ["tcp/10.0.0.2:7447"]
    assert _get(conf, "connect/retry")["period_max_ms"] == RETRY["period_max_ms"]
    assert _get(conf, "timestamping/enabled") == {"router": False}  # the file's own settings stay


def test_secure_is_merged_onto_a_config_file(tmp_path: Path) -> None:
    make_credentials(tmp_path / "creds")
    f = _file(tmp_path, '{ mode: "router" }')
    conf = router_config(["tcp/127.0.0.1:0"], secure=tmp_path / "creds", config_file=f)
    assert _get(conf, "access_control/enabled") is True
    assert _get(conf, "access_control/default_permission") == "deny"
    assert str(tmp_path / "creds") in str(_get(conf, "transport/auth/usrpwd/dictionary_file"))
    assert _get(conf, "transport/link/tx/lease") == LEASE_MS


def test_default_router_has_the_fleet_lease() -> None:
    conf = router_config(["tcp/127.0.0.1:0"])
    assert _get(conf, "transport/link/tx/lease") == LEASE_MS
    assert _get(conf, "mode") == "router"


@pytest.mark.parametrize(
    "text, why",
    [
        ('{ mode: "client" }', "mode"),
        ('{ mode: "router", access_control: { enabled: true } }', "drop --secure"),
    ],
)
def test_what_cannot_be_merged_is_refused(tmp_path: Path, text: str, why: str) -> None:
    make_credentials(tmp_path / "creds")
    with pytest.raises(RouterConfigError, match=why):
        router_config([], secure=tmp_path / "creds", config_file=_file(tmp_path, text))


def test_router_refuses_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert router.main(["--config", str(_file(tmp_path, '{ mode: "peer" }'))]) == 2
    err = capsys.readouterr().err
    assert err.startswith("router: error:") and err.count("\n") == 1
