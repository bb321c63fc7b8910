"""Whole robots in one process over an in-memory network with faults.

:mod:`memnet.vnet` is the network (loss, duplication, reordering, delay, kills,
freezes, blips, splits) on a virtual clock; :mod:`memnet.netsim` drives a fleet of
:class:`agents.robot.RobotNode` over it (``cobra sim --network memnet``);
:mod:`memnet.schedules` searches fault schedules for an unsafe one.

May import: ``planner``, ``token_protocol``, ``execution``, ``fleet``, ``agents``,
``simulator``.
"""
