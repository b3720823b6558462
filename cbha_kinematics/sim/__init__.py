"""Simulations built on the core, not part of the controller: kinematic-only IK tracking (``tracking``,
``cbha track``), the pneumatic tube bank's sinusoid tracking table (``pneumatics_demo``) and the closed loop
against the Cosserat-rod plant in lockstep simulated time (``plant_loop``)."""

__all__ = ["plant_loop", "pneumatics_demo", "tracking"]
