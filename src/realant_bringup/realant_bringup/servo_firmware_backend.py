"""The RealAnt firmware's USB-serial protocol, as a servo back-end.

The RealAnt's own board (an OpenCM9.04 running the `ant11_cmd_dxl` firmware)
talks to the servos itself and offers the host a line-based ASCII protocol at
115200 baud (the board appears as /dev/ttyACM0).

Host -> board, one command per line ending in '\\n':
- `s1 512 s2 600 ... s8 400`: goal positions, `sN X` pairs, N = servo id 1-8,
  X in servo units (512 = middle). The firmware writes X to the servo
  unchecked, so this back-end clamps X to 224-800, the range RealAnt's
  own software commands;
- `attach_servos` / `detach_servos`: torque on / off on all servos;
- `reset` (all goals 512) and `standup` (hips 512, ankles 224): the driver
  does not use these, because they jump the servos without its step limit
  (see servo_driver_node).

Board -> host, about every 21 ms (the firmware's loop sends when more than
20 ms have passed):

    meas <millis>\\t<8 present positions>\\t<8 goals>\\t<4 foot contacts>\\t<8 temperatures>\\t\\r\\n

(the firmware prints 'meas ' with a space, every value followed by a tab, and
Serial.println's '\\r\\n'; the parser splits on any whitespace). Other lines
are informational: '- recv: <the command it got>' echoes each command,
'- Failed to get present position 0x<mask>' says which servos' readings in the
previous meas line are only the goal (the firmware's fallback), and a greeting
at boot. The foot contact fields are printed as 0 by the firmware and are
ignored here; its temperature readout is commented out (prints 0) in the
published firmware, so temperatures are reported as they come.

Robust parsing: a line cut short, garbage bytes, or a wrong field count is
counted as a parse error, logged (throttled) and skipped; the next good line
is used. The firmware's millis gives the feedback its device time, so joint
velocities are differences over the firmware's clock rather than the host's
arrival jitter.
"""
import re
import termios
import time
from typing import Optional

import numpy as np
import serial

from realant_bringup.servo_backend import BackendError, ServoBackend, ServoFeedback

DEFAULT_PORT = '/dev/ttyACM0'
DEFAULT_BAUDRATE = 115200
# Goal positions RealAnt's own software sends (its hip and ankle ranges lie inside).
GOAL_MIN_UNITS, GOAL_MAX_UNITS = 224, 800
NUM_SERVOS = 8
# meas, millis, then 8 positions, 8 goals, 4 foot contacts, 8 temperatures
MEAS_FIELDS = 1 + 1 + NUM_SERVOS + NUM_SERVOS + 4 + NUM_SERVOS
# A line longer than this without a newline is garbage, not a slow line.
MAX_LINE_BYTES = 1024
# pyserial's read timeout: how long one read may wait for bytes before the loop looks again.
READ_SLICE_S = 0.005
_FAILED_MASK = re.compile(r'0x([0-9A-Fa-f]+)\s*$')


def format_goal_line(servo_ids, goal_units) -> bytes:
    """The firmware's position command for these servos, e.g. b's1 512 s2 600\\n', goals clamped to 224-800."""
    clamped = np.clip(np.asarray(goal_units, dtype=np.int64), GOAL_MIN_UNITS, GOAL_MAX_UNITS)
    return (' '.join(f's{servo_id} {int(units)}' for servo_id, units in zip(servo_ids, clamped)) + '\n').encode()


class FirmwareBackend(ServoBackend):
    streams_feedback = True

    def __init__(self, port, baudrate, servo_ids, logger, now_ns):
        super().__init__(port or DEFAULT_PORT, baudrate or DEFAULT_BAUDRATE, servo_ids, logger, now_ns)
        if sorted(self.servo_ids) != list(range(1, NUM_SERVOS + 1)):
            raise ValueError(f'the RealAnt firmware drives servo ids 1-{NUM_SERVOS}, got {self.servo_ids}')
        # The firmware's columns are servo ids 1..8; our arrays follow servo_ids.
        self._column = np.array(self.servo_ids) - 1
        self.serial: Optional[serial.Serial] = None
        self._buffer = bytearray()

    def connect(self):
        try:
            # exclusive: a second program on the same board would interleave commands.
            self.serial = serial.Serial(self.port, self.baudrate, timeout=READ_SLICE_S, write_timeout=0.5,
                                        exclusive=True)
            self.serial.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError, termios.error) as error:
            self.close()
            raise BackendError(f"cannot open RealAnt firmware port '{self.port}': {error}") from error
        self._buffer.clear()

    def write_goals(self, goal_units):
        self._write(format_goal_line(self.servo_ids, goal_units))

    def set_torque(self, enabled: bool) -> bool:
        self._write(b'attach_servos\n' if enabled else b'detach_servos\n')
        return True

    def _write(self, line: bytes):
        if self.serial is None:
            raise BackendError(f"RealAnt firmware port '{self.port}' is not open")
        try:
            self.serial.write(line)
        except (serial.SerialException, OSError) as error:
            self.counters.serial_errors += 1
            raise BackendError(f"writing to RealAnt firmware port '{self.port}' failed: {error}") from error

    def read_feedback(self, timeout_s: float) -> Optional[ServoFeedback]:
        if self.serial is None:
            raise BackendError(f"RealAnt firmware port '{self.port}' is not open")
        deadline = time.monotonic() + timeout_s   # not the node's clock: that may be simulated time
        while True:
            newline = self._buffer.find(b'\n')
            if newline >= 0:
                line = bytes(self._buffer[:newline])
                del self._buffer[:newline + 1]
                # Stamped now: the line's last byte has just arrived.
                feedback = self._parse_line(line, self.now_ns())
                if feedback is not None:
                    return feedback
                continue
            if len(self._buffer) > MAX_LINE_BYTES:
                self.counters.parse_errors += 1
                self._problem('garbage', f'discarded {len(self._buffer)} bytes without a line end '
                                         f'from {self.port} (garbage?)')
                self._buffer.clear()
            if time.monotonic() >= deadline:
                return None
            try:
                waiting = self.serial.in_waiting
                chunk = self.serial.read(waiting if waiting > 0 else 1)
            except (serial.SerialException, OSError) as error:
                self.counters.serial_errors += 1
                raise BackendError(f"reading RealAnt firmware port '{self.port}' failed: {error}") from error
            self._buffer.extend(chunk)

    def _parse_line(self, raw: bytes, stamp_ns: int) -> Optional[ServoFeedback]:
        """A meas line as feedback; anything else is handled (counted, logged) and gives None."""
        try:
            line = raw.decode('ascii').strip()
        except UnicodeDecodeError:
            self.counters.parse_errors += 1
            self._problem('garbage', f'non-ASCII bytes in a line from {self.port}: {raw[:40]!r}')
            return None
        if not line:
            return None
        if line.startswith('meas'):
            return self._parse_meas(line, stamp_ns)
        if line.startswith('- Failed'):
            # The firmware could not talk to some servos; their values in the last meas line are its fallback.
            self.counters.device_messages += 1
            match = _FAILED_MASK.search(line)
            if match and 'position' in line:
                self.counters.bad_readings += 1   # the meas line before this one holds goals in places
                mask = int(match.group(1), 16)
                for column in range(NUM_SERVOS):
                    if mask & (1 << column):
                        servo_id = column + 1
                        self.counters.servo_failures[servo_id] = self.counters.servo_failures.get(servo_id, 0) + 1
            self._problem('firmware', f'RealAnt firmware reports: {line}')
            return None
        if line.startswith('- ') or line.startswith('RealAnt says hello'):
            return None   # command echoes, confirmations, the boot greeting
        self.counters.parse_errors += 1
        self._problem('garbage', f'unrecognised line from {self.port}: {line[:60]!r}')
        return None

    def _parse_meas(self, line: str, stamp_ns: int) -> Optional[ServoFeedback]:
        fields = line.split()
        if fields[0] != 'meas' or len(fields) != MEAS_FIELDS:
            self.counters.parse_errors += 1
            self._problem('meas', f'meas line from {self.port} with {len(fields) - 1} values, '
                                  f'expected {MEAS_FIELDS - 1} (cut short or garbled): {line[:60]!r}')
            return None
        try:
            values = np.array([int(v) for v in fields[1:]], dtype=np.int64)
        except ValueError:
            self.counters.parse_errors += 1
            self._problem('meas', f'meas line from {self.port} with a non-integer value: {line[:60]!r}')
            return None
        millis = values[0]
        positions = values[1:1 + NUM_SERVOS]
        goals = values[1 + NUM_SERVOS:1 + 2 * NUM_SERVOS]
        temperatures = values[1 + 2 * NUM_SERVOS + 4:]
        if millis < 0 or (positions < 0).any() or (positions > 1023).any():
            self.counters.parse_errors += 1
            self._problem('meas', f'meas line from {self.port} with values out of range: {line[:60]!r}')
            return None
        return ServoFeedback(
            stamp_ns=stamp_ns,
            device_time_s=millis / 1000.0,
            position_units=positions[self._column],
            goal_units=goals[self._column],
            temperature_c=temperatures[self._column].astype(np.float64),
        )

    def close(self):
        if self.serial is not None:
            try:
                self.serial.close()
            except (serial.SerialException, OSError, termios.error):
                pass
        self.serial = None
