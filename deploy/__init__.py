"""COBRA fleet: deploy package."""
