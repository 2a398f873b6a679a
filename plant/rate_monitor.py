"""Rate enforcement for the commands the plant expects: counters per message and a watchdog.

The plant is the robot's hardware, and hardware enforces its input rates: a motor driver holds the
last duty only for so long, an RC servo sees one pulse per 20 ms slot. One :class:`RateMonitor`
per periodic message (DcMotorCmd every 1 ms, ServoPulse every 20 ms) classifies every decoded
frame by its Tick stamp (the feedback tick it answers) and, once per period, checks that the due
frame came.

Terms (plant iteration k publishes feedback k and applies the command stamped k-1):
- on time: stamp s arrives by iteration s + 1 (+ `late_slack` ticks in real time, where the
  firmware's own timer has its own phase: 1 tick for DcMotorCmd, 20 for ServoPulse);
- late: arrives after that, or older than the newest accepted stamp (reordered). A late frame
  newer than the last accepted one is still applied, as a driver applies what it gets;
- duplicated: the same stamp again; ignored;
- bad stamp: a stamp the plant has not published feedback for yet (s >= k); ignored, counted
  with the malformed frames;
- missing: a period with no new frame: in lockstep, the due stamp had not arrived when the plant
  stepped; in real time, no new frame arrived during the period. A period whose frame is missing
  and that later arrives late counts in both. In real time the 20 ms ServoPulse windows close at
  iterations k % 20 == 11, half a period away from where a pulse stamped 20 m nominally arrives
  (iteration 20 m + 1 plus the PC104 -> Atmega chain's 1-3 ms): with the window closing at
  20 m + 1, as in lockstep, an ordinary 1 ms jitter of that chain put a pulse now before, now after
  the boundary, i.e. an empty window next to a double one (measured: 7-11 % "missing" pulses
  while every pulse arrived within 3 ms). An RC servo's frame is set by its pulse train, not by a
  clock of its own, so a window phase-locked half a period off the pulses is what it sees. The
  1 ms DcMotorCmd keeps the strict rule: a tick stepped without a new command is a miss.

Attribution (real time, DcMotorCmd): a late or missing count in an iteration that started half
a period or more late, or right after an iteration that overran its period, is also counted in
``after_plant_overrun``: there the plant, not the firmware, shortened the time the firmware had
between the feedback and the deadline (the plant stalled or caught up periods back to back). The
counts stay in late / missing (a driver would have seen no new command either); the split says
whose lateness it was.

Watchdog: at the ``trip_after``-th consecutive missing period the plant puts the actuators in
their safe state; the next accepted frame clears it (recovery). The trip time is counted from the
moment the last good frame was due: the last command stamped s is due at iteration s + 1, and
with trip_after = 3 the safe state starts at iteration s + 1 + 3 * period. Numbers, chosen
deliberately:
- DcMotorCmd: trip at the 3rd missing 1 ms period: 3 ms after the last command was due (its duty
  acts for its own millisecond and is held for 2 more).
  CANopen's SYNC consumer faults at 1.5 periods; a CPython firmware over a user-space bus on a
  shared hypervisor misses about 0.1 % of 1 ms periods singly (DESIGN section 3), so 1.5 periods
  would trip on ordinary jitter, while 3 consecutive misses mean the controller has really stopped.
  3 ms of a stale duty moves a leg joint by a few mrad (2 rad/s x 3 ms = 6 mrad): harmless.
  Safe state: brake (H-bridge shorts the motor: damped, the robot sinks slowly instead of
  dropping), or coast by option (H-bridge open, as with Enable = 0).
- ServoPulse: trip at the 3rd missing 20 ms period: 60 ms after the last pulse was due (real time:
  60-70 ms, the windows' half-period phase). An RC
  servo already keeps its last pulse between slots and one lost pulse is normal on a 50 Hz link;
  60 ms without pulses means the servo controller is gone. Safe state: hold (a digital servo holds its last position), or limp by
  option (an analog servo without pulses lets go).
The monitor is armed by the first frame it accepts, or explicitly (in lockstep the plant arms
the monitors of the awaited nodes at iteration 1): hardware that has never been commanded is in its power-on state, not faulted.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

DC_PERIOD_TICKS = 1
SERVO_PERIOD_TICKS = 20
DC_TRIP_PERIODS = 3        # 3 ms
SERVO_TRIP_PERIODS = 3     # 60 ms
DC_SAFE_MODES = ("brake", "coast")
SERVO_SAFE_MODES = ("hold", "limp")


class DcWatchdog(IntEnum):
    """PlantStatus.DcWatchdog values (dbc/hsrv.dbc VAL_ table)."""
    OK = 0
    TRIPPED_BRAKE = 1
    TRIPPED_COAST = 2


class ServoWatchdog(IntEnum):
    """PlantStatus.ServoWatchdog values (dbc/hsrv.dbc VAL_ table)."""
    OK = 0
    TRIPPED_HOLD = 1
    TRIPPED_LIMP = 2


@dataclass
class RateCounters:
    """What happened to one periodic message; all plain counts (PlantStatus saturates them)."""

    accepted: int = 0
    late: int = 0
    missing: int = 0
    duplicated: int = 0
    bad_stamp: int = 0
    trips: int = 0
    recoveries: int = 0
    after_plant_overrun: int = 0   # real time: late or missing counts of periods the plant shortened

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class RateMonitor:
    """Counters and watchdog for one message due every `period_ticks` plant ticks.

    Per plant iteration k: feed every decoded frame with :meth:`offer` (stamp, k), then call
    :meth:`end_of_period` (k) once before stepping. `by_stamp` selects the lockstep rule for
    missing periods (the due stamp k-1 must have arrived) over the real-time rule (some new frame
    arrived during the period).
    """

    name: str
    period_ticks: int
    trip_after: int
    by_stamp: bool = True
    late_slack: int = 0
    phase: int = 0             # real time: periods close at iterations k with (k - 1 - phase) % period == 0
    counters: RateCounters = field(default_factory=RateCounters)
    last_stamp: int = -1
    armed: bool = False
    tripped: bool = False
    consecutive_missing: int = 0
    plant_late: bool = False   # set per iteration by the plant: it gave the firmware less than a period
    _new_this_period: bool = False
    _just_tripped: bool = False
    _just_recovered: bool = False

    def arm(self) -> None:
        self.armed = True

    def offer(self, stamp: int, tick: int) -> bool:
        """Classify a frame stamped `stamp` received at plant iteration `tick`; True = apply it."""
        c = self.counters
        if stamp >= tick:
            c.bad_stamp += 1
            return False
        if stamp == self.last_stamp:
            c.duplicated += 1
            return False
        if stamp < self.last_stamp:
            c.late += 1
            return False
        if tick > stamp + 1 + self.late_slack:
            c.late += 1
            c.after_plant_overrun += self.plant_late
        c.accepted += 1
        self.last_stamp = stamp
        self.armed = True
        self._new_this_period = True
        self.consecutive_missing = 0
        if self.tripped:
            self.tripped = False
            self._just_recovered = True
            c.recoveries += 1
        return True

    def is_due(self, tick: int) -> bool:
        """Whether iteration `tick` closes a period (stamp tick-1 starts one; shifted by `phase`)."""
        return tick >= 1 and (tick - 1 - self.phase) % self.period_ticks == 0

    def has_due(self, tick: int) -> bool:
        """Lockstep: whether the frame due at iteration `tick` (stamp tick-1) has been accepted."""
        return self.last_stamp >= tick - 1

    def end_of_period(self, tick: int) -> None:
        """Count a missing period if iteration `tick` closes one without its frame; trip the watchdog."""
        if tick < 1 or (tick - 1 - self.phase) % self.period_ticks:    # is_due(tick), inline
            return
        if self.armed:
            got = self.last_stamp >= tick - 1 if self.by_stamp else self._new_this_period   # has_due
            if not got:
                self.counters.missing += 1
                self.counters.after_plant_overrun += self.plant_late
                self.consecutive_missing += 1
                if not self.tripped and self.consecutive_missing >= self.trip_after:
                    self.tripped = True
                    self._just_tripped = True
                    self.counters.trips += 1
        self._new_this_period = False

    def take_transition(self) -> str | None:
        """'tripped' or 'recovered' once after the watchdog changed state (for the actuator), else None."""
        if self._just_tripped:
            self._just_tripped = False
            self._just_recovered = False
            return "tripped" if self.tripped else None
        if self._just_recovered:
            self._just_recovered = False
            return "recovered"
        return None

    @property
    def trip_time_ticks(self) -> int:
        """Longest time from the last due frame to the safe state, in plant ticks."""
        return self.trip_after * self.period_ticks


def dc_monitor(lockstep: bool, trip_after: int = DC_TRIP_PERIODS) -> RateMonitor:
    """The DcMotorCmd monitor: due every 1 ms; in real time one tick of phase slack."""
    return RateMonitor("DcMotorCmd", DC_PERIOD_TICKS, trip_after, by_stamp=lockstep,
                       late_slack=0 if lockstep else DC_PERIOD_TICKS)


def servo_monitor(lockstep: bool, trip_after: int = SERVO_TRIP_PERIODS) -> RateMonitor:
    """The ServoPulse monitor: due every 20 ms; in real time one period of phase slack, and its
    20 ms windows close half a period away from where pulses nominally arrive (see the module doc)."""
    return RateMonitor("ServoPulse", SERVO_PERIOD_TICKS, trip_after, by_stamp=lockstep,
                       late_slack=0 if lockstep else SERVO_PERIOD_TICKS,
                       phase=0 if lockstep else SERVO_PERIOD_TICKS // 2)


def saturate16(n: int) -> int:
    """A counter for a 16-bit status field: saturates at 65535 instead of wrapping."""
    return min(int(n), 0xFFFF)
