"""``python -m deploy.secure [DIR]``: write the generated JSON5 access-control files again.

Without ``DIR`` they go to ``deploy/secure/`` itself (commit them with the change of
``fleet/keys.py`` or ``fleet/acl.py`` that made them stale).
"""

from __future__ import annotations

import sys
from pathlib import Path

from deploy.secure import HERE, write_files


def main(argv: list[str] | None = None) -> int:
    """Write the files; print where."""
    args = sys.argv[1:] if argv is None else argv
    folder = Path(args[0]) if args else HERE
    folder.mkdir(parents=True, exist_ok=True)
    for path in write_files(folder):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
