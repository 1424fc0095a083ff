"""Is a vehicle ready to arm?  What a ground station reads before it tries.

A link listener that keeps what the vehicle says about itself: SYS_STATUS
(enabled sensors that are unhealthy, and the pre-arm check bit ArduPilot and
PX4 set), EKF_STATUS_REPORT (ArduPilot: a horizontal position estimate), the
GPS fix (GPS_RAW_INT, where it reaches us) and the last pre-arm STATUSTEXT
("PreArm: Need Position Estimate" from ArduPilot, "Preflight Fail: ..." from
PX4).  :meth:`Readiness.blockers` names what stands in the way; an empty list
means nothing is known to block it.  Arming is tried whenever the vehicle
has a position (:meth:`Readiness.may_try`) and its answer decides.  See
docs/architecture.md, "Real autopilots".
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mavsearch.fly.link import Message, mavlink

PREARM_PREFIXES = ("prearm", "preflight fail", "arming denied", "arm:")
# ArduPilot's EKF is ready for a mission once it has attitude and an absolute position
# (EKF_STATUS_FLAGS of the ardupilotmega dialect: the message is read where the link
# decodes that dialect, else SYS_STATUS and the PreArm texts tell the same).
EKF_ATTITUDE, EKF_VELOCITY_HORIZ, EKF_POS_HORIZ_ABS, EKF_UNINITIALIZED = 1, 2, 16, 1024
EKF_NEEDED = EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_POS_HORIZ_ABS
GPS_3D = mavlink.GPS_FIX_TYPE_3D_FIX
PREARM_TEXT_S = 35.0  # a pre-arm text is current this long (ArduPilot repeats it every 30 s)


def _sensor_names(bits: int) -> list[str]:
    names = []
    for value, entry in mavlink.enums["MAV_SYS_STATUS_SENSOR"].items():
        if value and bits & value and value & (value - 1) == 0:
            names.append(entry.name.removeprefix("MAV_SYS_STATUS_").removeprefix("SENSOR_"))
    return names


@dataclass
class Readiness:
    prearm_ok: bool | None = None  # the SYS_STATUS pre-arm bit, where reported
    unhealthy: list[str] = field(default_factory=list)
    ekf_ok: bool | None = None
    gps_fix: int | None = None
    text: str | None = None
    text_at_s: float = 0.0  # vehicle time of the text
    now_s: float = 0.0  # the last vehicle time seen

    def feed(self, msg: Message) -> None:
        kind = msg.get_type()
        boot = getattr(msg, "time_boot_ms", None)
        if isinstance(boot, int):
            self.now_s = boot / 1000.0
        if kind == "SYS_STATUS":
            enabled = msg.onboard_control_sensors_enabled
            health = msg.onboard_control_sensors_health
            present = msg.onboard_control_sensors_present
            prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
            if present & prearm:
                self.prearm_ok = bool(health & prearm)
                if self.prearm_ok:
                    self.text = None
            # Only sensors both present and enabled count: PX4 SITL marks its RC receiver
            # enabled but absent (and the pre-arm bit healthy but absent).
            self.unhealthy = _sensor_names(enabled & present & ~health & ~prearm)
        elif kind == "EKF_STATUS_REPORT":
            flags = int(msg.flags)
            self.ekf_ok = flags & EKF_NEEDED == EKF_NEEDED and not \
                flags & EKF_UNINITIALIZED
        elif kind == "GPS_RAW_INT":
            self.gps_fix = int(msg.fix_type)
        elif kind == "STATUSTEXT":
            text = str(msg.text).rstrip("\x00").strip()
            if text.lower().startswith(PREARM_PREFIXES):
                self.text, self.text_at_s = text, self.now_s

    def may_try(self) -> bool:
        """Worth asking to arm: nothing says the vehicle has no position.  Unhealthy
        sensors and pre-arm flags do not hold the attempt back (ArduPlane SITL reports
        TERRAIN unhealthy when no ground station serves terrain, yet arms): the
        autopilot's own answer decides, and its PreArm text names the blocker."""
        return self.ekf_ok is not False and (self.gps_fix is None or self.gps_fix >= GPS_3D)

    def blockers(self) -> list[str]:
        """What keeps the vehicle from arming, in its own words where it gave them."""
        out = []
        if self.text is not None and self.now_s - self.text_at_s <= PREARM_TEXT_S:
            out.append(f'"{self.text}"')
        if self.prearm_ok is False and not out:
            out.append("pre-arm checks failing (SYS_STATUS)")
        if self.unhealthy:
            out.append("unhealthy: " + ", ".join(self.unhealthy))
        if self.ekf_ok is False:
            out.append("EKF has no position estimate")
        if self.gps_fix is not None and self.gps_fix < GPS_3D:
            out.append(f"GPS fix type {self.gps_fix} (3D needed)")
        return out
