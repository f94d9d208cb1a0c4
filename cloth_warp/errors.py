"""Errors that cloth_warp reports to its users: each names the field (or file) and the offending value."""


class ClothWarpError(Exception):
    """Base class of every error cloth_warp raises on purpose."""


class SceneError(ClothWarpError, ValueError):
    """A scene description (TOML file or Python objects) is invalid.

    Attributes:
        field: dotted path of the offending field, e.g. ``cloth[0].mass``.
        reason: what is wrong with it, including the value that was given.
    """

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}" if field else reason)

    def under(self, prefix: str) -> "SceneError":
        """The same error with ``prefix`` put in front of its field path."""
        field = f"{prefix}.{self.field}" if self.field and not self.field.startswith("[") else prefix + self.field
        return SceneError(field, self.reason)


class StabilityError(ClothWarpError, ValueError):
    """An explicit substep count lies beyond the explicit integrator's stability limit."""


class SimulationError(ClothWarpError, RuntimeError):
    """The simulation could not continue (non-finite or runaway state, device failure)."""
