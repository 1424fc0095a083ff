"""A scripted vehicle that plays what real PX4 and ArduPilot did to a ground station.

Not our emulator: a small table-driven peer (:class:`Behaviour` flags) that
speaks MAVLink over real loopback UDP with pymavlink as its codec.
:class:`ScriptedPeer` is sans-IO (``handle(msg, now)`` and ``tick(now)``
return what to send, ``now`` in vehicle seconds); :class:`UdpPeer` runs one
in a thread against a ground station listening on a port.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M

PX4, ARDUPILOT = M.MAV_AUTOPILOT_PX4, M.MAV_AUTOPILOT_ARDUPILOTMEGA
COPTER_MODES = {"AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6}
PLANE_MODES = {"AUTO": 10, "RTL": 11, "LOITER": 12, "GUIDED": 15}
PX4_MISSION, PX4_LOITER = (4 << 16) | (4 << 24), (4 << 16) | (3 << 24)
PX4_TAKEOFF = (4 << 16) | (2 << 24)
HOME = (47.397742, 8.545594, 488.0)


@dataclass(frozen=True)
class Behaviour:
    """One row of the table: what this vehicle does differently."""

    autopilot: int = PX4
    mav_type: int = M.MAV_TYPE_QUADROTOR
    legacy_request: bool = False  # asks with MISSION_REQUEST; frames 5/6 only as ITEM_INT
    home_item0: bool = False  # ArduPilot: item 0 is home
    in_progress: int = 0  # COMMAND_ACK IN_PROGRESS this many times (0.4 s wall apart) first
    invalid_sequence_once: bool = False  # one MISSION_ACK INVALID_SEQUENCE mid-transfer
    cancel_first_upload: bool = False  # OPERATION_CANCELLED in the middle of the first upload
    # PX4: gives up the first upload halfway on its own clock, silently ("Operation
    # timeout", no ACK), and answers items outside a transfer with MAV_MISSION_ERROR.
    gives_up_first_upload: bool = False
    stale_ack: bool = False  # a stale MISSION_ACK ACCEPTED right after MISSION_COUNT
    duplicate_requests: bool = False  # asks for every item twice
    foreign_requests: bool = False  # also asks another ground station (254) for items
    nan_crash: bool = False  # a NaN in any command parameter kills it (ArduPilot SITL)
    completed_stays_stopped: bool = False  # ArduPilot: a finished mission stays stopped
    rtl_at_end: bool = False  # ArduPlane: mission end -> RTL
    ready_after_s: float = 0.0  # arming FAILED with a PreArm text before this vehicle time
    deny_interval: bool = False  # SET_MESSAGE_INTERVAL DENIED; REQUEST_DATA_STREAM works
    start_after_ack_s: float = 0.0  # mission not startable this long after the upload ACK
    do_item_at_once: bool = False  # PX4: a current DO item runs at once, reports the next
    item_s: float = 1.0  # vehicle seconds to fly each NAV item
    streaming: bool = True  # sends GLOBAL_POSITION_INT without being asked
    wpnav_max_cms: float = 2000.0  # the most WPNAV_SPEED it takes
    # SYS_STATUS (present, enabled, health) instead of the pre-arm bit alone, e.g. PX4
    # SITL's RC receiver enabled but absent, ArduPlane's TERRAIN unhealthy without a GCS.
    sys_status: tuple[int, int, int] | None = None
    ack_delay_s: float = 0.0  # every COMMAND_ACK this many wall seconds late (a loaded SITL)
    silent: frozenset[int] = frozenset()  # commands it never acknowledges
    lost_acks: frozenset[int] = frozenset()  # commands it carries out, their ACK lost
    unanswered_first: int = 0  # the first this many commands get no ACK (lost on the way)
    home_after_s: float | None = None  # ArduPilot: positions near 0, 0 and no home before this
    camera_heartbeat: bool = False  # a camera component (100) on its system, disarmed, mode 0

    @property
    def ardupilot(self) -> bool:
        return self.autopilot == ARDUPILOT

    @property
    def modes(self) -> dict[str, int]:
        return COPTER_MODES if self.mav_type == M.MAV_TYPE_QUADROTOR else PLANE_MODES


@dataclass
class ScriptedPeer:
    b: Behaviour
    sysid: int = 1
    mav: M.MAVLink = field(init=False)
    crashed: bool = False
    items: list[M.MAVLink_message] = field(default_factory=list)
    current: int = 0
    running: bool = False
    complete: bool = False
    mode: str = "GUIDED"
    armed: bool = False
    streaming: bool = False
    uploads: int = 0
    accepted_at: float = -1e9
    legacy_items: int = 0  # MISSION_ITEM (legacy) received
    no_transfer_errors: int = 0  # items it answered MAV_MISSION_ERROR (outside a transfer)
    item_answers: dict[int, int] = field(default_factory=dict)  # seq -> answers received
    commands: list[M.MAVLink_message] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=lambda: {
        "WPNAV_SPEED": 1000.0, "MPC_XY_VEL_MAX": 12.0, "COM_DISARM_PRFLT": 10.0,
        "MIS_TKO_LAND_REQ": 2.0})
    # Integer parameters, their bytes in PARAM_*'s float as PX4 sends them (bytewise).
    int_params: frozenset[str] = frozenset({"MIS_TKO_LAND_REQ"})
    sent_current: list[int] = field(default_factory=list)
    _up: dict[str, object] | None = None
    _last: dict[str, float] = field(default_factory=dict)
    _pending: list[tuple[float, M.MAVLink_message]] = field(default_factory=list)
    _item_t: float = 0.0

    def __post_init__(self) -> None:
        self.mav = M.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        self.streaming = self.b.streaming
        if not self.b.ardupilot:
            self.mode = "LOITER"

    # -------------------------------------------------------------- inbound

    def handle(self, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
        if self.crashed:
            return []
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            params = [msg.param1, msg.param2, msg.param3, msg.param4]
            if kind == "COMMAND_LONG":
                params += [msg.param5, msg.param6, msg.param7]
            if self.b.nan_crash and any(math.isnan(p) for p in params):
                self.crashed = True  # SIGFPE in is_equal<float,float>
                return []
            self.commands.append(msg)
            if len(self.commands) <= self.b.unanswered_first:
                return []
            return self._command(msg, now)
        if kind == "MISSION_COUNT":
            return self._count(msg, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(msg, now)
        if kind == "MISSION_SET_CURRENT":
            return self._set_current(int(msg.seq), now)
        if kind == "PARAM_SET":
            name = msg.param_id.rstrip("\x00")
            value = float(msg.param_value)
            if name in self.int_params and not self.b.ardupilot:
                value = float(struct.unpack("<i", struct.pack("<f", value))[0])
            if name == "WPNAV_SPEED":
                value = min(value, self.b.wpnav_max_cms)
            self.params[name] = value
            if name in ("MAV1_POSITION", "SR0_POSITION"):
                self.streaming = True
            return [self._param(name)]
        if kind == "PARAM_REQUEST_READ":
            name = msg.param_id.rstrip("\x00")
            return [self._param(name)] if name in self.params else []
        if kind == "REQUEST_DATA_STREAM" and msg.req_stream_id == M.MAV_DATA_STREAM_POSITION:
            self.streaming = bool(msg.start_stop)
        return []

    def _param(self, name: str) -> M.MAVLink_message:
        value, kind = self.params[name], M.MAV_PARAM_TYPE_REAL32
        if name in self.int_params:
            kind = M.MAV_PARAM_TYPE_INT32
            if not self.b.ardupilot:
                value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return M.MAVLink_param_value_message(name.encode(), value, kind, len(self.params), 0)

    def _ack(self, command: int, result: int) -> M.MAVLink_message:
        return M.MAVLink_command_ack_message(command, result, 0, 0, 255, 190)

    def _command(self, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
        c = msg.command
        if c in self.b.silent:
            return []
        result = self._result(msg, now)
        if c in self.b.lost_acks:
            return []  # done, but the ACK never reaches the ground station
        if c == M.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == M.MAVLINK_MSG_ID_HOME_POSITION \
                and result == M.MAV_RESULT_ACCEPTED:
            return [self._ack(c, result), self._home()]
        if self.b.ack_delay_s:
            self._pending.append((time.monotonic() + self.b.ack_delay_s, self._ack(c, result)))
            return []
        if self.b.in_progress and result == M.MAV_RESULT_ACCEPTED:
            for i in range(self.b.in_progress):
                self._pending.append((time.monotonic() + 0.4 * i,
                                      self._ack(c, M.MAV_RESULT_IN_PROGRESS)))
            self._pending.append((time.monotonic() + 0.4 * self.b.in_progress,
                                  self._ack(c, result)))
            return []
        out = [self._ack(c, result)]
        if result == M.MAV_RESULT_FAILED and c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            out.append(self._text("PreArm: Need Position Estimate"))
        return out

    def _result(self, msg: M.MAVLink_message, now: float) -> int:
        c, b = msg.command, self.b
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if b.deny_interval or msg.param3 != 0:
                return M.MAV_RESULT_DENIED
            self.streaming = True
            return M.MAV_RESULT_ACCEPTED
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if now < b.ready_after_s:
                return M.MAV_RESULT_FAILED
            self.armed = msg.param1 == 1
            return M.MAV_RESULT_ACCEPTED
        startable = self.items and now >= self.accepted_at + b.start_after_ack_s
        if c == M.MAV_CMD_DO_SET_MODE:
            mode = self._mode_from(msg)
            if mode == "AUTO":
                if not startable:
                    return M.MAV_RESULT_TEMPORARILY_REJECTED
                if self.mode == "AUTO" and b.ardupilot:
                    return M.MAV_RESULT_ACCEPTED  # returns early: nothing restarts
                self._start(now)
            elif mode is None:
                return M.MAV_RESULT_UNSUPPORTED
            self.mode = mode
            return M.MAV_RESULT_ACCEPTED
        if c == M.MAV_CMD_MISSION_START:
            if not startable:
                return M.MAV_RESULT_DENIED
            if b.ardupilot and (msg.param1 or msg.param2):
                return M.MAV_RESULT_DENIED
            self.mode = "AUTO"
            self._start(now)
            return M.MAV_RESULT_ACCEPTED
        if c == M.MAV_CMD_REQUEST_MESSAGE and self.b.home_after_s is not None:
            return M.MAV_RESULT_ACCEPTED if self._has_home(now) else M.MAV_RESULT_FAILED
        if c in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_REPOSITION,
                 M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LOITER_UNLIM):
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _has_home(self, now: float) -> bool:
        return self.b.home_after_s is None or now >= self.b.home_after_s

    def _home(self) -> M.MAVLink_message:
        return M.MAVLink_home_position_message(int(HOME[0] * 1e7), int(HOME[1] * 1e7),
                                               int(HOME[2] * 1000), 0, 0, 0, [1, 0, 0, 0],
                                               0, 0, 0)

    def _mode_from(self, msg: M.MAVLink_message) -> str | None:
        if self.b.ardupilot:
            return {v: k for k, v in self.b.modes.items()}.get(int(msg.param2))
        main, sub = int(msg.param2), int(msg.param3)
        return {(4, 4): "AUTO", (4, 3): "LOITER", (4, 5): "RTL"}.get((main, sub))

    def _start(self, now: float) -> None:
        if self.complete or not self.running:
            if self.complete:
                self.current = (self.b.home_item0 and 1) or 0
            self.running, self.complete = True, False
            self._item_t = now
            self._enter(now)

    # -------------------------------------------------------------- mission

    def _request(self, seq: int, target: int = 255) -> M.MAVLink_message:
        if self.b.legacy_request:
            return M.MAVLink_mission_request_message(target, 190, seq, 0)
        return M.MAVLink_mission_request_int_message(target, 190, seq, 0)

    def _count(self, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
        self.uploads += 1
        self._up = {"count": int(msg.count), "next": 0, "buf": [], "t": now, "n": self.uploads}
        out = []
        if self.b.stale_ack:
            out.append(M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_ACCEPTED, 0))
        if self.b.foreign_requests:  # another ground station's transfer, on the same link
            out.append(self._request(int(msg.count) - 1, target=254))
        out.append(self._request(0))
        if self.b.duplicate_requests:
            out.append(self._request(0))
        return out

    def _item(self, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
        up = self._up
        if msg.get_type() == "MISSION_ITEM":
            self.legacy_items += 1
            if msg.frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                self._up = None  # PX4: "IGN MISSION_ITEM: Invalid item"
                return [M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_UNSUPPORTED_FRAME,
                                                      0)]
        seq = int(msg.seq)
        self.item_answers[seq] = self.item_answers.get(seq, 0) + 1
        if up is None:
            if self.b.gives_up_first_upload:  # "IGN MISSION_ITEM: No transfer"
                self.no_transfer_errors += 1
                return [M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_ERROR, 0)]
            return []
        if self.b.gives_up_first_upload and up["n"] == 1 and seq == int(up["count"]) // 2:
            self._up = None  # its 5 s ran out before this item came: idle, says nothing
            return []
        if seq != up["next"]:
            if self.b.invalid_sequence_once:
                return [M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_INVALID_SEQUENCE, 0)]
            return []
        up["buf"].append(msg)  # type: ignore[attr-defined]
        up["next"] = seq + 1
        count = int(up["count"])  # type: ignore[arg-type]
        if self.b.cancel_first_upload and up["n"] == 1 and seq == count // 2:
            self._up = None
            return [M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_OPERATION_CANCELLED, 0)]
        if seq + 1 < count:
            out = [self._request(seq + 1)]
            if self.b.duplicate_requests or (self.b.invalid_sequence_once and seq == 0):
                out.append(self._request(seq + 1))
            return out
        self.items = list(up["buf"])  # type: ignore[arg-type]
        self._up = None
        self.accepted_at = now
        if not self.b.completed_stays_stopped:
            self.complete = False
        self.current = 1 if self.b.home_item0 else 0
        ack = M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_ACCEPTED, 0)
        return [ack, *(self._enter(now) if self.running else [])]

    def _set_current(self, seq: int, now: float) -> list[M.MAVLink_message]:
        if not 0 <= seq < len(self.items):
            return []
        self.current = seq  # only the index: a completed mission stays stopped
        self._item_t = now
        out = self._enter(now) if self.running else []
        return [*out, self._mission_current()]

    def _enter(self, now: float) -> list[M.MAVLink_message]:
        """PX4 runs DO items as soon as they are current and reports the next one."""
        out = []
        while self.b.do_item_at_once and self.current < len(self.items) and \
                self.items[self.current].command >= M.MAV_CMD_NAV_LAST:
            out.append(M.MAVLink_mission_item_reached_message(self.current))
            self.current += 1
        return out

    def _mission_current(self) -> M.MAVLink_message:
        state = 5 if self.complete else (3 if self.running else 2)
        self.sent_current.append(self.current)
        return M.MAVLink_mission_current_message(self.current, len(self.items), state)

    def _advance(self, now: float) -> list[M.MAVLink_message]:
        if not self.running or self.mode != "AUTO" or now - self._item_t < self.b.item_s:
            return []
        self._item_t = now
        item = self.items[self.current] if self.current < len(self.items) else None
        if item is not None and item.command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return []  # loiters for ever
        out = [M.MAVLink_mission_item_reached_message(self.current)]
        self.current += 1
        if self.current >= len(self.items):
            self.current = len(self.items) - 1
            self.running, self.complete = False, True
            if self.b.rtl_at_end:
                self.mode = "RTL"
        else:
            out += self._enter(now)
        return out

    # -------------------------------------------------------------- outbound

    def _text(self, text: str) -> M.MAVLink_message:
        return M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, text.encode())

    def _every(self, name: str, period: float, now: float) -> bool:
        if now - self._last.get(name, -1e9) >= period:
            self._last[name] = now
            return True
        return False

    def custom_mode(self) -> int:
        if self.b.ardupilot:
            return self.b.modes[self.mode]
        return {"AUTO": PX4_MISSION, "LOITER": PX4_LOITER, "RTL": (4 << 16) | (5 << 24),
                "GUIDED": PX4_LOITER}[self.mode]

    def tick(self, now: float) -> list[M.MAVLink_message]:
        if self.crashed:
            return []
        out = self._advance(now)
        ms = int(now * 1000)
        if self._every("hb", 1.0, now):
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            out.append(M.MAVLink_heartbeat_message(self.b.mav_type, self.b.autopilot, base,
                                                   self.custom_mode(), M.MAV_STATE_ACTIVE, 3))
            ready = now >= self.b.ready_after_s
            prearm = M.MAV_SYS_STATUS_PREARM_CHECK
            present, enabled, health = self.b.sys_status or (
                prearm, prearm, prearm if ready else 0)
            out.append(M.MAVLink_sys_status_message(present, enabled, health,
                                                    0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
            out.append(self._mission_current())
            if not ready and self._every("prearm", 2.0, now):
                out.append(self._text("PreArm: Need Position Estimate"))
        if self.streaming and self._every("pos", 0.2, now):
            # Before home, ArduPilot's estimate is dead reckoning from 0, 0 (near it, not on it).
            lat, lon = HOME[:2] if self._has_home(now) else (-0.001048, -0.002265)
            out.append(M.MAVLink_global_position_int_message(
                ms, int(lat * 1e7), int(lon * 1e7), int((HOME[2] + 30) * 1000),
                30_000, 0, 0, 0, 9000))
        wall = time.monotonic()
        due = [m for t, m in self._pending if t <= wall]
        self._pending = [(t, m) for t, m in self._pending if t > wall]
        return out + due


class UdpPeer:
    """Runs a :class:`ScriptedPeer` over loopback UDP, sending to a listening ground station."""

    def __init__(self, behaviour: Behaviour, gcs_port: int, speed: float = 10.0) -> None:
        self.peer = ScriptedPeer(behaviour)
        self.speed = speed
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.dest = ("127.0.0.1", gcs_port)
        self.received: list[M.MAVLink_message] = []
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._parser = M.MAVLink(None)
        self._parser.robust_parsing = True
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._camera = M.MAVLink(None, srcSystem=self.peer.sysid, srcComponent=100)
        self._camera_hb = 0.0

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    def __enter__(self) -> UdpPeer:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _send(self, msgs: list[M.MAVLink_message]) -> None:
        for m in msgs:
            self.sock.sendto(m.pack(self.peer.mav), self.dest)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, OSError):
                data = b""
            if data:
                for msg in self._parser.parse_buffer(data) or []:
                    if msg.get_type() == "BAD_DATA":
                        continue
                    self.received.append(msg)
                    self._send(self.peer.handle(msg, self.now()))
            self._send(self.peer.tick(self.now()))
            if self.peer.b.camera_heartbeat and time.monotonic() - self._camera_hb > 0.1:
                self._camera_hb = time.monotonic()
                hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_CAMERA, M.MAV_AUTOPILOT_INVALID,
                                                 0, 0, M.MAV_STATE_ACTIVE, 3)
                self.sock.sendto(hb.pack(self._camera), self.dest)
