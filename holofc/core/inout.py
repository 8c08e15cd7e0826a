"""What the shell hands the flight core each tick, and what the core hands back.

The shell fills a CoreInput with what arrived since the last tick (serial reads and
Zenoh samples with their arrival times, link changes, ground requests), calls
FlightCore.step (holofc.core.pipeline) and acts on the CoreOutput. Plain data: no
clock, port or socket here either.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["CoreInput", "CoreOutput", "Request", "SHUTDOWN_PATH", "UC_STATE_NAMES"]

SHUTDOWN_PATH = "sys/shutdown"     # a request the shell makes of SIGTERM / SIGINT
UC_STATE_NAMES = {0: "DISARMED", 1: "ARMED", 2: "STOPPED_TIMEOUT", 3: "STOPPED_CMD",
                  4: "STOPPED_KILL"}


@dataclass(slots=True)
class Request:
    """A ground request (Zenoh query) or the shell's shutdown request."""

    rid: int                 # the shell's handle for the reply
    path: str                # "param/set", "cmd/arm", ..., SHUTDOWN_PATH
    payload: bytes | None    # the query's payload, as received


@dataclass(slots=True)
class CoreInput:
    """What arrived since the last tick, in arrival order per list. The shell appends,
    the core reads it in step(), the shell clears it (after logging it for replay)."""

    imu: list = field(default_factory=list)       # (t_arrival_ns, bytes) serial reads
    uc: list = field(default_factory=list)        # (t_arrival_ns, bytes)
    mocap: list = field(default_factory=list)     # (t_arrival_ns, payload bytes)
    links: list = field(default_factory=list)     # (t_ns, "imu" | "uc", up, reason)
    requests: list = field(default_factory=list)  # Request
    uc_written: int = 0      # the last tick's uc_tx: 1 written, -1 refused, 0 none

    def clear(self) -> None:
        # (a test of a list costs a fraction of a call; most ticks most lists are empty)
        if self.imu:
            self.imu.clear()
        if self.uc:
            self.uc.clear()
        if self.mocap:
            self.mocap.clear()
        if self.links:
            self.links.clear()
        if self.requests:
            self.requests.clear()
        self.uc_written = 0

    @property
    def empty(self) -> bool:
        return not (self.imu or self.uc or self.mocap or self.links or self.requests)


@dataclass(slots=True)
class CoreOutput:
    """What one step asks of the shell (reused: valid until the next step)."""

    uc_tx: bytes = b""                # frames for the uC link, to write now
    replies: list = field(default_factory=list)   # (rid, reply object)
    log_metadata: list = field(default_factory=list)  # (name, {str: str}) for the flight log
    saves: list = field(default_factory=list)     # (rid, Params, path): param/save jobs
    events: list = field(default_factory=list)    # Event, new this tick
    row: tuple | None = None          # the flight-log row of this tick (log open)
    log_open: dict | None = None      # open a flight log: its metadata (str -> str)
    log_close: bool = False           # close the flight log (after this tick's row)
    telemetry_due: bool = False       # publish telemetry/state (core.state_obj())
    summary: dict | None = None       # a flight ended: its summary (core part)
    flight_started: bool = False      # a fly command started a flight this tick
    timer_shift_ns: int = 0           # move the following deadlines by this much
    ready: bool = False               # both links up for the first time (sd_notify READY)
    status: str = ""                  # new state / action text (sd_notify STATUS)
    stopping: str = ""                # a shutdown began: what it does (sd_notify STOPPING)
    exit: bool = False                # shutdown complete: the shell may exit now
    lat_imu_ns: int = 0               # arrival of the IMU frame this SPIN_CMD answers
    lat_mocap_ns: int = 0             # arrival of the pose this SPIN_CMD answers

    def clear(self) -> None:
        self.uc_tx = b""
        if self.replies:   # (as CoreInput.clear)
            self.replies.clear()
        if self.saves:
            self.saves.clear()
        if self.log_metadata:
            self.log_metadata.clear()
        if self.events:
            self.events.clear()
        self.row = None
        self.log_open = None
        self.log_close = False
        self.telemetry_due = False
        self.summary = None
        self.flight_started = False
        self.timer_shift_ns = 0
        self.ready = False
        self.status = ""
        self.stopping = ""
        self.exit = False
        self.lat_imu_ns = 0
        self.lat_mocap_ns = 0
