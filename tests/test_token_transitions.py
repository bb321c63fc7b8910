"""Every entry of the token node's transition table is reached by some scene of the unit
tests (handover: test_token_core.py; recovery and the commit rule: test_token_faults.py),
through the one shared harness (tests/transitions.py)."""

from __future__ import annotations

import test_token_core
import test_token_faults
from transitions import TABLE, missing, reached


def test_every_transition_in_the_table_is_reached() -> None:
    seen = reached(*test_token_core.pairs()) | reached(*test_token_faults.pairs())
    assert seen <= TABLE
    assert not missing(seen), f"table entries no scene reaches: {missing(seen)}"
