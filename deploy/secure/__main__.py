"""``python -m deploy.secure DIR``: write the JSON5 configs of a certificates folder again
(after an edit of ``DIR/fleet.json``)."""

from __future__ import annotations

import sys
from pathlib import Path

from deploy.secure import write_files


def main(argv: list[str] | None = None) -> int:
    """Write the files; print where."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m deploy.secure DIR", file=sys.stderr)
        return 2
    try:
        paths = write_files(Path(args[0]))
    except (OSError, ValueError) as exc:
        print(f"deploy.secure: error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
