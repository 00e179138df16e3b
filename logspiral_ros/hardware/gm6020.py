"""DJI GM6020 CAN protocol: frame codec, ID planning, multi-turn unwrapping, unit conversion.

Pure functions and small value classes, no I/O (see REFERENCE.md section 2):
- commands: one 8-byte frame carries four motor slots, big-endian int16, slot = (id-1) % 4;
  current mode 0x1FE (IDs 1-4) / 0x2FE (IDs 5-7), +-16384 = +-3 A;
  voltage mode 0x1FF / 0x2FF, +-25000 = supply voltage (newer firmware);
- feedback 0x204 + id: angle uint16 0..8191, speed int16 rpm, torque current int16
  (same scale as the current command), temperature uint8 deg C.
Decoders never raise: a frame that is not valid feedback decodes to ``None``.
"""
from __future__ import annotations

import dataclasses
import enum
import math
import struct
from collections.abc import Iterable, Mapping

COUNTS_PER_TURN = 8192
CURRENT_FULL_SCALE = 16384          # raw value for CURRENT_FULL_SCALE_A
CURRENT_FULL_SCALE_A = 3.0          # A
VOLTAGE_LIMIT_DEFAULT = 25000       # raw; 25000 = 24 V on current firmware
FEEDBACK_BASE = 0x204
MOTOR_IDS = range(1, 8)
MAX_SPEED_RPM = 320.0               # no-load speed at 24 V (datasheet)
FEEDBACK_FILTER = {'can_id': 0x200, 'can_mask': 0x7F0, 'extended': False}

_FEEDBACK = struct.Struct('>HhhB')   # angle, rpm, current, temperature (+ 1 unused byte)
_COMMAND = struct.Struct('>4h')


class ProtocolError(ValueError):
    """An invalid motor ID plan; the message names the offending value and the allowed ones."""


class Mode(enum.Enum):
    CURRENT = 'current'
    VOLTAGE = 'voltage'


_COMMAND_IDS = {Mode.CURRENT: (0x1FE, 0x2FE), Mode.VOLTAGE: (0x1FF, 0x2FF)}


def command_id(mode: Mode, motor_id: int) -> int:
    """CAN ID of the command frame that carries ``motor_id``'s slot."""
    return _COMMAND_IDS[mode][0 if motor_id <= 4 else 1]


def command_slot(motor_id: int) -> int:
    return (motor_id - 1) % 4


def feedback_id(motor_id: int) -> int:
    return FEEDBACK_BASE + motor_id


def command_ids(mode: Mode, motor_ids: Iterable[int]) -> list[int]:
    """The command frame IDs needed for these motors (sorted, each once)."""
    return sorted({command_id(mode, m) for m in motor_ids})


def check_motor_ids(motor_ids: Iterable[int], mode: Mode,
                    reserved_can_ids: Iterable[int] = ()) -> None:
    """Reject IDs outside 1-7, duplicates, and IDs whose command or feedback CAN ID is
    already used by another device on the bus (e.g. a C620 answers on 0x201-0x208)."""
    seen: set[int] = set()
    reserved = set(reserved_can_ids)
    for m in motor_ids:
        if isinstance(m, bool) or not isinstance(m, int) or m not in MOTOR_IDS:
            raise ProtocolError(f'motor id {m!r}: allowed 1..7 (DIP switch)')
        if m in seen:
            raise ProtocolError(f'motor id {m}: duplicate; allowed: distinct ids 1..7')
        seen.add(m)
        for can_id in (feedback_id(m), command_id(mode, m)):
            if can_id in reserved:
                raise ProtocolError(
                    f'motor id {m}: CAN id 0x{can_id:03X} collides with reserved_can_ids')


def clamp_raw(value: float, limit: int) -> int:
    """Round to the nearest count, saturate to +-limit (limit <= 32767)."""
    if not math.isfinite(value):
        return 0
    return int(max(-limit, min(limit, round(value))))


def encode_commands(mode: Mode, raw: Mapping[int, int]) -> list[tuple[int, bytes]]:
    """Frames ``(can_id, 8 bytes)`` carrying every motor's raw command; unused slots are 0."""
    frames: dict[int, list[int]] = {}
    for motor_id, value in raw.items():
        slots = frames.setdefault(command_id(mode, motor_id), [0, 0, 0, 0])
        slots[command_slot(motor_id)] = clamp_raw(value, 32767)
    return [(can_id, _COMMAND.pack(*slots)) for can_id, slots in sorted(frames.items())]


def decode_command(can_id: int, data: bytes) -> tuple[Mode, dict[int, int]] | None:
    """Inverse of :func:`encode_commands` for one frame (used by the emulator); None if the
    frame is not a GM6020 command."""
    for mode, ids in _COMMAND_IDS.items():
        if can_id in ids and len(data) == 8:
            base = 1 if can_id == ids[0] else 5
            values = _COMMAND.unpack(bytes(data))
            return mode, {base + i: v for i, v in enumerate(values) if base + i <= 7}
    return None


@dataclasses.dataclass(frozen=True)
class Feedback:
    """One decoded feedback frame, raw protocol units."""

    motor_id: int
    angle: int          # 0..8191
    rpm: int
    current: int        # raw, +-16384 = +-3 A
    temperature: int    # deg C


def _int16(value: float) -> int:
    return int(max(-32768, min(32767, round(value)))) if math.isfinite(value) else 0


def encode_feedback(fb: Feedback) -> tuple[int, bytes]:
    data = _FEEDBACK.pack(fb.angle % COUNTS_PER_TURN, _int16(fb.rpm), _int16(fb.current),
                          max(0, min(255, round(fb.temperature))))
    return feedback_id(fb.motor_id), data + b'\x00'


def decode_feedback(can_id: int, data: bytes, is_extended: bool = False) -> Feedback | None:
    """A feedback frame, or None for anything else (wrong ID, DLC, angle out of range)."""
    try:
        motor_id = can_id - FEEDBACK_BASE
        if is_extended or motor_id not in MOTOR_IDS or len(data) != 8:
            return None
        angle, rpm, current, _ = _FEEDBACK.unpack_from(bytes(data))
        if angle >= COUNTS_PER_TURN:
            return None
        return Feedback(motor_id, angle, rpm, current, data[6])
    except (TypeError, ValueError, struct.error):
        return None


def amps_to_raw(amps: float) -> float:
    return amps * CURRENT_FULL_SCALE / CURRENT_FULL_SCALE_A


def raw_to_amps(raw: float) -> float:
    return raw * CURRENT_FULL_SCALE_A / CURRENT_FULL_SCALE


def ambiguity_limit(max_speed_rpm: float = MAX_SPEED_RPM) -> float:
    """Longest feedback gap (s) in which the rotor cannot move half a turn at full speed."""
    return 0.5 / (max_speed_rpm / 60.0)


# A rotor reading at most this speed before and after a long gap, at most a quarter turn
# away, and whose creep at that speed (+ 1 rpm of quantisation) covers at most a quarter
# turn in the gap, is taken to have rested or crept: it would have had to spin up, turn
# some three quarters of a turn more and slow down again within the gap to fool the
# nearest-wrap choice (a long gap of steady creep is flagged: it can hide a turn).
# (Flagging every long gap at rest made a CPU hiccup at start-up stop the controller's
# position commanding; at 2 rpm the same hiccup still did it while the controller's start
# crept the slack cable taut at 2-3 rpm. The closing turns the drum at up to about 40 rpm,
# so a gap in it is still flagged.)
REST_RPM = 10
_REST_COUNTS = COUNTS_PER_TURN // 4


class Unwrapper:
    """Multi-turn angle from the absolute 0..8191 encoder.

    Within :func:`ambiguity_limit` the nearest-wrap choice is exact. A longer gap is
    flagged, unless the rotor rested on both sides of it (:data:`REST_RPM`, within a
    quarter turn); the turn count is then guessed from the speed field (mean of the two
    rpm readings), which is right for a roughly constant speed but cannot be guaranteed.
    """

    def __init__(self, max_speed_rpm: float = MAX_SPEED_RPM, center: int = 0) -> None:
        self.limit = ambiguity_limit(max_speed_rpm)
        self.center = center             # the first reading starts within half a turn of it
        self.counts: int | None = None   # multi-turn position, counts
        self._last: tuple[int, int, float] | None = None   # angle, rpm, time

    def reset(self) -> None:
        self.counts = None
        self._last = None

    def update(self, angle: int, rpm: int, now: float) -> tuple[int, bool]:
        """Feed one reading at time ``now`` (s); returns (multi-turn counts, gap_flagged).

        The first reading is placed within half a turn of ``center``.
        """
        half = COUNTS_PER_TURN // 2
        if self._last is None:
            self.counts = self.center + (angle - self.center + half) % COUNTS_PER_TURN - half
            self._last = (angle, rpm, now)
            return self.counts, False
        last_angle, last_rpm, last_time = self._last
        gap = now - last_time
        delta = (angle - last_angle + half) % COUNTS_PER_TURN - half
        fastest = max(abs(rpm), abs(last_rpm))    # of the two readings
        creep = (fastest + 1) / 60.0 * COUNTS_PER_TURN * gap     # counts, at that speed
        rested = fastest <= REST_RPM and abs(delta) <= _REST_COUNTS and creep <= _REST_COUNTS
        flagged = gap > self.limit and not rested
        if flagged:
            expected = 0.5 * (rpm + last_rpm) / 60.0 * COUNTS_PER_TURN * gap
            delta += COUNTS_PER_TURN * round((expected - delta) / COUNTS_PER_TURN)
        self.counts += delta
        self._last = (angle, rpm, now)
        return self.counts, flagged


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Mounting of one motor: joint = direction * (rotor - zero_offset), SI at this edge."""

    direction: int = 1                  # +1 or -1
    zero_offset: float = 0.0            # rad of rotor angle that is joint zero
    torque_constant: float = 0.741      # N*m/A

    def position(self, counts: int) -> float:
        return self.direction * (counts * 2 * math.pi / COUNTS_PER_TURN - self.zero_offset)

    def velocity(self, rpm: float) -> float:
        return self.direction * rpm * 2 * math.pi / 60.0

    def effort(self, current_raw: float) -> float:
        return self.direction * raw_to_amps(current_raw) * self.torque_constant

    def current_for(self, effort: float) -> float:
        """Rotor current (A, signed as the motor sees it) for a joint effort (N*m)."""
        return self.direction * effort / self.torque_constant

    def zero_counts(self) -> int:
        """Rotor counts at joint zero: the unwrapper starts within half a turn of it."""
        return round(self.zero_offset * COUNTS_PER_TURN / (2 * math.pi))
