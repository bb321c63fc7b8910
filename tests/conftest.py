"""Shared fixtures: the reference data folder (skip when absent) and tiny environments."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

REFERENCE = Path(
    os.environ.get(
        "COBRA_REFERENCE",
        Path(__file__).resolve().parents[2] / "shared" / "reference" / "cobra-icaps2015",
    )
)


@pytest.fixture(scope="session")
def reference() -> Path:
    """The shared ICAPS-2015 reference folder; skips the test when it is absent."""
    if not (REFERENCE / "envs").is_dir():
        pytest.skip(
            f"shared reference data not found at {REFERENCE} "
            "(set COBRA_REFERENCE to the cobra-icaps2015 folder to run this test)"
        )
    return REFERENCE


@pytest.fixture(autouse=True, scope="session")
def _cache_dir(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep on-disk tables of the test run out of the user's cache."""
    os.environ.setdefault("COBRA_CACHE_DIR", str(tmp_path_factory.mktemp("cobra-cache")))


@pytest.fixture(autouse=True)
def _identity_env() -> Iterator[None]:
    """A test that runs a command in-process with ``--secure`` (which sets the certificate
    variable for its children) must not leave it to the tests after it: they would all
    speak TLS to plain routers."""
    from fleet.acl import CERTS_ENV, OPERATOR_ENV

    keep = {k: os.environ.get(k) for k in (CERTS_ENV, OPERATOR_ENV)}
    yield
    for k, v in keep.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
