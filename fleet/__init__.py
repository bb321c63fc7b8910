"""The fleet's contracts, shared by every component (robots, world, monitor, viz, deploy).

- :mod:`fleet.keys`: every Zenoh key expression;
- :mod:`fleet.messages`: the wire messages (pydantic models);
- :mod:`fleet.wire`: msgpack for machines, JSON for people;
- :mod:`fleet.clock`: the shared fleet clock;
- :mod:`fleet.bus`: the thin asyncio adapter over a Zenoh session (the only module here
  that imports zenoh or asyncio).
"""
