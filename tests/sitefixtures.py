"""Drawn site fixtures written by the tests (and by the benchmark commands in
docs/BENCHMARKS.md): a map_server occupancy map as PGM + YAML.

    python tests/sitefixtures.py OUT_FOLDER [PIXELS]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def write_ros_map(
    folder: Path,
    size: tuple[int, int] = (120, 80),
    *,
    truncate: bool = False,
    ascii_pgm: bool = False,
) -> Path:
    """A drawn map at 0.1 m per pixel: walls around, shelves, an unknown patch; the YAML path.

    Layout in fractions of the map (rows from the top): a shelf across rows 3/8-1/2 from
    1/6 to 3/4 of the width, a second shelf at 5/8-11/16 from the west wall to 5/12, and
    an unknown (grey, 205) patch in the south-east corner.
    """
    w, h = size
    img = np.full((h, w), 254, dtype=np.uint8)
    img[:3] = img[-3:] = 0
    img[:, :3] = img[:, -3:] = 0
    img[3 * h // 8 : h // 2, w // 6 : 3 * w // 4] = 0
    if h >= 160:
        img[5 * h // 8 : 11 * h // 16, 3 : 5 * w // 12] = 0
    img[3 * h // 4 : h - 3, 5 * w // 6 : w - 3] = 205
    if ascii_pgm:
        body = f"P2\n{w} {h}\n255\n".encode() + " ".join(map(str, img.ravel().tolist())).encode()
    else:
        data = img.tobytes()[: -w * 5] if truncate else img.tobytes()
        body = f"P5\n# drawn in the test\n{w} {h}\n255\n".encode() + data
    (folder / "map.pgm").write_bytes(body)
    y = folder / "map.yaml"
    y.write_text(
        "image: map.pgm\nresolution: 0.1\norigin: [-1.0, -2.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return y


if __name__ == "__main__":
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 300
    print(write_ros_map(out, (n, n)))
