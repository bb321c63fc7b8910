"""Loading an environment by name or path, and the time step δ that goes with a site.

:func:`load_environment` takes a built-in name (:mod:`planner.builtin`), an ICAPS-2015
``.xml`` file, a project ``.json`` file (the format of :mod:`planner.envfile`) or a
site file (:mod:`planner.sites`).
"""

from __future__ import annotations

from pathlib import Path

from planner.envfile import load_env_json
from planner.environment import EnvError, Environment, RobotSpec
from planner.sites import SiteOptions, is_site_file, load_site, parse_spec

__all__ = ["ICAPS_DELTA", "default_delta", "load_environment"]


ICAPS_DELTA = 0.54
"""The time step δ (s) the 2015 study used with its ``.xml`` sites."""


def default_delta(spec: str) -> float:
    """The time step δ (s) for the site ``spec`` names (the study's for its files)."""
    from planner.terp import DELTA

    return ICAPS_DELTA if spec.lower().endswith(".xml") else DELTA


def load_environment(
    spec: str, radius: float | None = None, options: SiteOptions | None = None
) -> Environment:
    """An environment by built-in name, ICAPS ``.xml``, project ``.json`` or site file.

    Site files (Open-RMF building / nav graph YAML, map_server YAML, MovingAI ``.map``) go
    through :mod:`planner.sites`, with ``options`` and any ``FILE#key=value,...`` suffix.
    ``radius`` (m) overrides the body radius. Raises :class:`EnvError` on bad input.
    """
    path, extra = parse_spec(spec)
    if extra or options is not None or is_site_file(path):
        opts = (options or SiteOptions()).with_(**extra)
        if radius is not None:
            opts = opts.with_(radius=radius)
        if not is_site_file(path):
            raise EnvError(f"{spec}: site options apply to .yaml and .map files only")
        return load_site(path, opts).env
    if spec.lower().endswith(".xml"):
        from planner.icaps import load_icaps_xml  # xml only when needed (~1 MB per agent)

        env = load_icaps_xml(spec, radius=radius)
    elif spec.lower().endswith(".json"):
        env = load_env_json(spec)
    else:
        from planner.builtin import BUILTIN, builtin

        if spec in BUILTIN:
            env = builtin(spec)
        elif Path(spec).exists():
            raise EnvError(
                f"{spec}: unknown file type (expected .xml, .json, .building.yaml, .yaml or .map)"
            )
        else:
            known = ", ".join(sorted(BUILTIN))
            raise EnvError(f"{spec}: not a built-in environment ({known}) nor an existing file")
    if radius is not None and radius != env.robot.radius:
        if not radius > 0:
            raise EnvError(f"radius must be positive, got {radius}")
        env = Environment(
            env.name,
            env.boundary,
            env.obstacles,
            env.roadmap,
            env.endpoints,
            RobotSpec(radius=radius, vmax=env.robot.vmax),
            env.source,
        )
    return env
