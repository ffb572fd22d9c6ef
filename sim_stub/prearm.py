"""Pre-arm readiness of a stub vehicle, and what each autopilot says while it lacks it.

A vehicle boots without a GPS fix. `Readiness` says when, in simulated seconds, it has
a 3-D fix, then a home (the EKF origin), then a position estimate good enough to arm in
a mode that needs one. `failures` names what still fails in the autopilot's own words,
as ArduCopter 4.7 and PX4 1.16 SITL word them (docs/sitl-behaviours.md): ArduPilot
checks position only in the modes that need it, and answers an arming command with one
"Arm: ..." text per failure; PX4 gives one generic refusal.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim_stub import personality as pm

# ArduCopter modes whose arming checks need a position (its mode_requires_GPS).
POSITION_MODES = frozenset({pm.GUIDED, pm.AUTO, pm.LOITER, pm.RTL, pm.LAND})
PREARM_PERIOD_S = 30.0  # ArduPilot shows failing pre-arm checks every 30 s of boot time
PX4_DENIED = "Arming denied: Resolve system health failures first"


@dataclass(frozen=True)
class Readiness:
    """Simulated seconds: boot to fix, fix to home, home to a usable position."""

    fix_s: float = 2.0
    home_s: float = 1.0
    position_s: float = 3.0

    def has_fix(self, since_boot: float) -> bool:
        return since_boot >= self.fix_s

    def home_set(self, since_boot: float) -> bool:
        return since_boot >= self.fix_s + self.home_s

    def position_ok(self, since_boot: float) -> bool:
        return since_boot >= self.fix_s + self.home_s + self.position_s


def failures(p: pm.Personality, r: Readiness, since_boot: float, mode: str) -> list[str]:
    """The failing pre-arm checks, without the "PreArm: " / "Arm: " prefix."""
    if p is pm.PX4:
        return [] if r.position_ok(since_boot) else [PX4_DENIED]
    if mode not in POSITION_MODES:
        return []  # the stub's sensors are always calibrated and consistent
    if not r.has_fix(since_boot):
        return ["GPS 1: Bad fix"]
    if not r.home_set(since_boot):
        return ["AHRS: waiting for home"]
    if not r.position_ok(since_boot):
        return ["Need Position Estimate"]
    return []


def arm_texts(p: pm.Personality, failed: list[str]) -> list[str]:
    """The STATUSTEXTs answering a refused arming command."""
    return failed if p is pm.PX4 else [f"Arm: {f}" for f in failed]
