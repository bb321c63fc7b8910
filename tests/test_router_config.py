"""The router's config: project defaults, link settings, --connect and --secure survive a
hand-written --config; what cannot be merged is refused in one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from deploy import router
from deploy.certs import init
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
    init(tmp_path / "certs", "demo", ["r0", "r1"])
    f = _file(tmp_path, '{ mode: "router" }')
    conf = router_config(
        ["tcp/127.0.0.1:0"], ["tcp/10.0.0.2:7447"], secure=tmp_path / "certs", config_file=f
    )
    assert _get(conf, "access_control/enabled") is True
    assert _get(conf, "access_control/default_permission") == "deny"
    assert _get(conf, "transport/link/protocols") == ["tls"]
    assert _get(conf, "transport/link/tls/enable_mtls") is True
    assert str(tmp_path / "certs") in str(_get(conf, "transport/link/tls/listen_certificate"))
    # TLS links only: tcp endpoints are taken as tls
    assert _get(conf, "listen/endpoints") == ["tls/127.0.0.1:0"]
    assert _get(conf, "connect/endpoints") == ["tls/10.0.0.2:7447"]
    assert _get(conf, "transport/link/tx/lease") == LEASE_MS


def test_secure_without_certificates_is_refused_in_one_line(tmp_path: Path) -> None:
    with pytest.raises(RouterConfigError, match="secure init"):
        router_config(["tls/127.0.0.1:0"], secure=tmp_path)


@pytest.mark.integration
def test_a_router_on_an_outside_address_without_secure_warns() -> None:
    assert router.loopback("tcp/127.0.0.1:7447") and router.loopback("tcp/localhost:1")
    assert not router.loopback("tcp/0.0.0.0:7447") and not router.loopback("tcp/10.1.2.3:7")
    for listen, warned in (("tcp/0.0.0.0:0", True), ("tcp/127.0.0.1:0", False)):
        proc = subprocess.Popen(
            [sys.executable, "-m", "deploy.router", "--listen", listen],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout is not None and router.READY in proc.stdout.readline()
        finally:
            proc.terminate()
        _, err = proc.communicate(timeout=10)
        assert ("WARNING" in err and "without --secure" in err) is warned, err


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
    init(tmp_path / "certs", "demo", ["r0"])
    with pytest.raises(RouterConfigError, match=why):
        router_config([], secure=tmp_path / "certs", config_file=_file(tmp_path, text))


def test_router_refuses_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert router.main(["--config", str(_file(tmp_path, '{ mode: "peer" }'))]) == 2
    err = capsys.readouterr().err
    assert err.startswith("router: error:") and err.count("\n") == 1
