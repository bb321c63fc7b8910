"""The fleet's contracts, shared by every component (robots, world, monitor, viz, deploy).

- :mod:`fleet.keys`: every Zenoh key expression;
- :mod:`fleet.messages`: the wire messages (pydantic models);
- :mod:`fleet.wire`: msgpack for machines, JSON for people;
- :mod:`fleet.clock`: the shared fleet clock;
- :mod:`fleet.recording`: the one recording schema (``.cobra`` files) and its recorder;
- :mod:`fleet.acl`: who may do what on which key, generated from the keys;
- :mod:`fleet.links`: link settings and router configs;
- :mod:`fleet.departures`: each robot's log of the trajectories it departed on;
- :mod:`fleet.cli`: command lines generated from pydantic configs;
- :mod:`fleet.bus`: the thin asyncio adapter over a Zenoh session (with ``links``, the
  only modules here that import zenoh or asyncio).

May import: ``token_protocol`` (the one definition of a trajectory's departure).
"""
