"""Processes of a clusterspace fleet: robot agents, the centralized controller, the
supervisor, the tools that start, follow and measure fleets, and the command line.

One folder per concern: ``core`` (what every process shares), ``scenario``, ``robot``,
``bases``, ``fleet``, ``runs`` and ``views``; ``controller.py`` and ``supervisor.py`` are the
two fleet-wide processes; ``cli.py`` is the table of commands.
"""
