"""Importers for sites drawn in other tools: Open-RMF, ROS occupancy maps, MovingAI grids.

:func:`load_site` picks the importer from the file (``*.building.yaml``: traffic-editor
building; ``*.map``: MovingAI; other ``*.yaml``: a map_server map if it has ``image``, a
nav graph if its levels hold lanes in metres). Options come as :class:`SiteOptions` or as
a ``FILE#key=value,...`` suffix (:func:`planner.sites.common.parse_spec`).
"""

from __future__ import annotations

from pathlib import Path

from planner.environment import EnvError
from planner.sites.common import SiteImport, SiteOptions, parse_spec, read_yaml

__all__ = ["SiteImport", "SiteOptions", "is_site_file", "load_site", "parse_spec"]

SUFFIXES = (".map", ".yaml", ".yml")


def is_site_file(path: str) -> bool:
    """Whether ``path`` names a file one of the importers reads (by its suffix)."""
    return path.lower().endswith(SUFFIXES)


def kind_of(path: str | Path) -> str:
    """``building``, ``navgraph``, ``rosmap`` or ``movingai`` for a site file."""
    p = Path(path)
    low = p.name.lower()
    if low.endswith(".map"):
        return "movingai"
    if low.endswith((".building.yaml", ".building.yml")):
        return "building"
    raw = read_yaml(p, "site YAML")
    if isinstance(raw, dict):
        if "image" in raw:
            return "rosmap"
        if "rmf_fleet" in raw:
            raise EnvError(f"{p}: this is a fleet config; pass it with --fleet-config")
        levels = raw.get("levels")
        if isinstance(levels, dict) and levels:
            first = next(iter(levels.values())) or {}
            return "building" if "measurements" in first or "walls" in first else "navgraph"
    raise EnvError(f"{p}: not a site file this project reads (building, nav graph, map_server map)")


def load_site(path: str | Path, opts: SiteOptions | None = None) -> SiteImport:
    """Import the site file at ``path``; :class:`EnvError` with one line on bad input."""
    opts = opts or SiteOptions()
    p = Path(path)
    if not p.exists():
        raise EnvError(f"{p}: no such file")
    kind = kind_of(p)
    if kind == "movingai":
        from planner.sites.movingai import load_movingai

        return load_movingai(p, opts)
    if kind == "rosmap":
        from planner.sites.rosmap import load_rosmap

        return load_rosmap(p, opts)
    from planner.sites.rmf import load_building, load_navgraph

    return load_building(p, opts) if kind == "building" else load_navgraph(p, opts)
