"""COBRA fleet: cobra_cli package."""
