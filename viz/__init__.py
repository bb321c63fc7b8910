"""COBRA fleet: viz package."""
