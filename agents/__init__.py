"""Processes of a clusterspace fleet: robot agents, controller, supervisor, command line."""
