"""The simulated world around the robots: the world process that moves their bodies
(:mod:`simulator.world`), the monitor process and its sans-IO core that judge them
(:mod:`simulator.monitor`, :mod:`simulator.monitor_core`), the thesis task stream, a
simulated run's configuration and its metrics.

May import: ``planner``, ``execution``, ``fleet``, ``agents``.
"""
