"""Starting and driving whole fleets: plans, launching, control, ``run``, the fork server,
network-namespace hosts and their drills, identities, the router and ``inject``.

May import: every other package of ``agents`` except the command table (``agents.cli``), and
``cluster``, ``transport``.
"""
