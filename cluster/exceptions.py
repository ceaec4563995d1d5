"""Errors raised by the cluster-space maths.

Every error subclasses a built-in exception, so callers that do not know this package can still
catch ``ValueError``. Messages name what was wrong and where (robot, variable, edge).
"""

from __future__ import annotations

__all__ = ["NotInvertibleError", "SingularityError", "SpecificationError"]


class SpecificationError(ValueError):
    """A cluster definition, shape, gain or trajectory that cannot be used as given."""


class SingularityError(ValueError):
    """A configuration at (or numerically too near) a singularity of the kinematics.

    Parameters
    ----------
    message : str
        What is singular and where.
    condition : float
        Condition number of the Jacobian at the configuration (``inf`` when undefined).
    """

    def __init__(self, message: str, condition: float = float("inf")) -> None:
        super().__init__(f"{message} (condition number {condition:.3g})")
        self.condition = condition


class NotInvertibleError(ValueError):
    """Inverse kinematics asked of a definition that does not determine the robots' poses.

    Under-defined definitions (for example distance-only potential fields, which leave the
    formation's rotation free) have forward kinematics and Jacobians but no unique inverse.
    """
