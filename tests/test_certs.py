"""The fleet's certificates (deploy/certs.py) and ``cobra secure`` (cobra_cli/secure_cmd.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cryptography import x509

from cobra_cli.main import main as cobra
from deploy.certs import common_name, expand_robots, init
from fleet import acl


def test_robot_ranges_expand() -> None:
    assert expand_robots("r0..r3") == ["r0", "r1", "r2", "r3"]
    assert expand_robots("a, b,r8..r9") == ["a", "b", "r8", "r9"]
    for bad in ("r3..r1", "r0..x3", "a..b"):
        with pytest.raises(ValueError, match="range"):
            expand_robots(bad)


def test_init_writes_one_private_certificate_per_identity(tmp_path: Path) -> None:
    out = tmp_path / "fleet"
    m = init(out, "demo", ["r0", "r1"], ["alice"], hosts=["hostA", "10.0.0.5"])
    assert m.identities() == ["r0", "r1", "alice", "world", "monitor", "viewer", "router"]
    assert out.stat().st_mode & 0o777 == 0o700
    assert {p.stat().st_mode & 0o777 for p in out.iterdir()} == {0o600}
    ca = x509.load_pem_x509_certificate((out / acl.CA).read_bytes())
    for ident in m.identities():
        pem = acl.cert_path(out, ident).read_bytes()
        assert common_name(pem) == ident
        cert = x509.load_pem_x509_certificate(pem)
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # raises if another key signed it
    router = x509.load_pem_x509_certificate(acl.cert_path(out, "router").read_bytes())
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    names = {str(v) for v in san.get_values_for_type(x509.DNSName)}
    ips = {str(v) for v in san.get_values_for_type(x509.IPAddress)}
    assert {"localhost", "hostA"} <= names and {"127.0.0.1", "10.0.0.5"} <= ips
    robot = x509.load_pem_x509_certificate(acl.cert_path(out, "r0").read_bytes())
    with pytest.raises(x509.ExtensionNotFound):  # names no host: cannot pose as the router
        robot.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    assert acl.Manifest.load(out) == m


def test_init_never_overwrites_a_ca_and_refuses_bad_names(tmp_path: Path) -> None:
    init(tmp_path / "f", "demo", ["r0"])
    with pytest.raises(FileExistsError, match="already"):
        init(tmp_path / "f", "demo", ["r0"])
    with pytest.raises(ValueError, match="reserved"):
        init(tmp_path / "g", "demo", ["router"])


def test_cobra_secure_init_and_revoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "f"
    args = ["secure", "init", "--fleet", "demo", "--robots", "r0..r2", "--out", str(out)]
    assert cobra(args) == 0
    assert "ca.key stays off the fleet" in capsys.readouterr().out
    assert (out / "router.json5").is_file() and (out / "r1.json5").is_file()
    assert cobra(args) == 2  # a second init: one line, no overwrite
    err = capsys.readouterr().err
    assert err.startswith("cobra: error:") and err.count("\n") == 1
    assert cobra(["secure", "revoke", "r1", "--dir", str(out)]) == 0
    assert json.loads((out / "fleet.json").read_text())["robots"] == ["r0", "r2"]
    assert not (out / "r1.json5").exists()
    assert '"cn-r1"' not in (out / "router.json5").read_text()
    assert cobra(["secure", "revoke", "r1", "--dir", str(out)]) == 2
    assert "no robot or operator" in capsys.readouterr().err
