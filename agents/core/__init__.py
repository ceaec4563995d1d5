"""What every fleet process shares: the service skeleton, the ordering rule, shape and
trajectory tracking, process handling."""
