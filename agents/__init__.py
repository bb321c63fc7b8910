"""COBRA fleet: agents package."""
