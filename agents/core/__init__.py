"""What every fleet process shares: the service skeleton, the ordering rule and the roster it
keeps of states and liveness, shape and
trajectory tracking, process handling."""
