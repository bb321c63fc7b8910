"""The evaluation and every benchmark.

The fast simulation (:mod:`evaluation.fastsim`, AgentCores with an in-process FIFO
token), the ORCA baseline, the thesis sweep (COBRA vs ORCA), the delay sweep, the batch
bench, and the benches of the planners, the token handover, the publication caches and
late subscribers.

May import: every package but ``cobra_cli``.
"""
