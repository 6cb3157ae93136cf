"""Safety: the pre-flight verdict on a mission over a DEM (``check_mission`` -> ``Verdict``)."""

from terrafollow.safety.preflight import Finding, PreflightLimits, Severity, Verdict, check_mission

__all__ = ["Finding", "PreflightLimits", "Severity", "Verdict", "check_mission"]
