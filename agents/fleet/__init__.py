"""Starting and driving whole fleets: plans, launching, control, run, the fork server,
network-namespace hosts and identities."""
