"""Batch coordination of many start-goal pairs at once: prioritized planning (PP) and
k-step penalty method (kPM) over TERP (:mod:`batch.methods`, :mod:`batch.penalty`).
Pure computation.

May import: ``planner``.
"""
