"""The ``cobra`` command: one module a sub-command (``cobra env``, ``sim``, ``bench``,
``batch``, ``replay``/``view``, ``task``, ``fleet``).

May import: every package.
"""
