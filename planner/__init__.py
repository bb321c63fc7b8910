"""Pure computation: geometry, sites and their importers, roadmaps, trajectories, the exact
collision judge (:mod:`planner.collision`) and the best-response planners (SIPP, the
default, and TERP; :func:`planner.planners.make_planner`).

May import: nothing else of ours (numpy, networkx, shapely, scipy, yaml only).
"""
