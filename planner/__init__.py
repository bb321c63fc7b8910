"""Pure computation: geometry, environments, roadmaps, trajectories, collision check, TERP."""
