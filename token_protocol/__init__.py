"""COBRA fleet: token_protocol package."""
