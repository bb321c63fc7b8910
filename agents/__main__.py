"""``python -m agents``: one robot agent process."""

import sys

from agents.process import main

sys.exit(main())
