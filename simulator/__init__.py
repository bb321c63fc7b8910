"""COBRA fleet: simulator package."""
