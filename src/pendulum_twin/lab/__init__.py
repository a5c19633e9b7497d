"""The Lab-1 API: :class:`DigitalTwin` with the course skeleton's names (docs/lab1.md)."""

from .digital_twin import MODES, PARAM_ATTRIBUTES, DigitalTwin, MotorProfile

__all__ = ["DigitalTwin", "MotorProfile", "MODES", "PARAM_ATTRIBUTES"]
