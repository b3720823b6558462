"""Simulations built on the core, not part of the controller: kinematic-only IK tracking (``tracking``,
``cbha track``) and the pneumatic tube bank's sinusoid tracking table (``pneumatics_demo``)."""

__all__ = ["pneumatics_demo", "tracking"]
