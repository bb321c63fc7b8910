"""Running a fleet: the launchers and the processes they start.

The whole fleet on one machine (:mod:`deploy.local`), the Zenoh router, the task
dispatcher, chaos runs, fleets over network-namespace hosts and the judge of their
departure logs, a secured fleet's certificates (:mod:`deploy.certs`) and Zenoh configs
(``deploy/secure/``).

May import: ``planner``, ``token_protocol``, ``execution``, ``fleet``, ``agents``,
``simulator``, ``viz``.
"""
