"""``python -m agents``: one robot agent process.

The agent answers an acceptor's query on Zenoh's thread (:mod:`agents.process`), which
must take the interpreter lock first. While the agent plans in its worker thread (the
holder's plan, or, with speculative planning, the plan made while waiting for the token)
the lock passes to a waiting thread only every switch interval, 5 ms by default: each
accept it answers then waits up to that long (``python -m evaluation.commit_parts
--gil``). :data:`SWITCH_INTERVAL` bounds that wait; a thread that runs alone is not
slowed by it (the lock is handed over only when another thread asks for it).
"""

import sys

from agents.process import main

SWITCH_INTERVAL = 0.0005
"""The interpreter's switch interval in the agent process (s)."""

sys.setswitchinterval(SWITCH_INTERVAL)
sys.exit(main())
