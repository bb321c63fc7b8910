"""How committed plans become motion, as pure computation.

Committed trajectories cut into occurrences and their precedence graph
(:mod:`execution.precedence`), the executor that moves late bodies by precedence or by
the clock (:mod:`execution.executor`), delay models (:mod:`execution.delays`) and the
planning view of late robots (:mod:`execution.planning_view`). No I/O, no clock.

May import: ``planner``.
"""
