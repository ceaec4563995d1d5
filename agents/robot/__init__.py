"""The robot agent: one process per robot, its roles, repair, timing and link."""
