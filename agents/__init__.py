"""Processes of a clusterspace fleet: robot agents, centralized controller, supervisor and the command line."""  # noqa: E501
