"""Pictures: environments and plots, replays of recordings (GIF, MP4, HTML), the live
web view of a running fleet.

May import: ``planner``, ``fleet``.
"""
