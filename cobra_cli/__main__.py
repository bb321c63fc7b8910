"""``python -m cobra_cli`` = ``cobra``."""

import sys

from cobra_cli.main import main

sys.exit(main())
