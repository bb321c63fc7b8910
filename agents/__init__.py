"""The robot: one sans-IO state machine per robot and the adapter that runs it.

:class:`agents.robot.RobotNode` joins :class:`agents.agent_core.AgentCore` (tasks,
windows, plans, departure, arrival), the token (:class:`token_protocol.node.TokenNode`),
the task book and the journal; :mod:`agents.process` is its Zenoh adapter
(``python -m agents``), which moves bytes, arms timers and runs the planner in a thread.

May import: ``planner``, ``token_protocol``, ``execution``, ``fleet``.
"""
