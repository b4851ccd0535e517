"""A serial device on a pseudo-terminal, reached through a stable path, that can be unplugged.

The base of the stand-ins that speak a servo board's protocol to a driver:
the RealAnt firmware backed by PyBullet (realant_firmware.py, used by
realant_sim's `servo_port`), and the tests' fakes (tests/fakes/).

The device end is the pty master, served by a thread; the driver opens the
slave through a symlink, like the /dev/serial/by-id/... link udev makes for a
USB adapter. `unplug()` closes the pty (the driver's next read or write fails
as with a pulled USB cable: EIO) and removes the link; `replug()` makes a new
pty behind the same link, as udev does when the adapter comes back.

A pty has no baud rate: it accepts whatever termios speed the driver sets
(B115200, B1000000) and moves bytes as fast as both ends go.
"""
import os
import select
import threading
import time
import tty
from pathlib import Path


class PseudoSerialDevice:
    TICK_S = 0.002

    def __init__(self, link_path):
        self.link_path = Path(link_path)
        self.lock = threading.RLock()
        self.master = self.slave = None
        self._stop = threading.Event()
        self._open_pty()
        self._thread = threading.Thread(target=self._serve, name=type(self).__name__, daemon=True)

    @property
    def port(self) -> str:
        return str(self.link_path)

    def _open_pty(self):
        master, slave = os.openpty()
        # Raw before the driver opens it: no echo of what we send, no line editing of what it sends.
        tty.setraw(slave)
        os.set_blocking(master, False)
        # Keeping the slave open makes the master readable/writable before the driver opens it.
        self.master, self.slave = master, slave
        staging = self.link_path.with_name(self.link_path.name + '.new')
        if staging.is_symlink():
            staging.unlink()
        staging.symlink_to(os.ttyname(slave))
        os.replace(staging, self.link_path)

    def unplug(self):
        with self.lock:
            if self.master is None:
                return
            os.close(self.master)
            os.close(self.slave)
            self.master = self.slave = None
            if self.link_path.is_symlink():
                self.link_path.unlink()

    def replug(self):
        with self.lock:
            if self.master is None:
                self._open_pty()
                self.on_replug()

    def write(self, data: bytes):
        """Send bytes to the driver; like a USB device whose host is not reading, drop what does not fit."""
        with self.lock:
            if self.master is None:
                return
            try:
                os.write(self.master, data)
            except (BlockingIOError, OSError):
                pass

    def _serve(self):
        while not self._stop.is_set():
            with self.lock:
                master = self.master
            if master is None:
                time.sleep(self.TICK_S)
                with self.lock:
                    self.on_tick(time.monotonic())
                continue
            try:
                ready, _, _ = select.select([master], [], [], self.TICK_S)
                data = os.read(master, 4096) if ready else b''
            except (OSError, ValueError):
                data = b''   # unplugged under our feet, or nobody has the slave open
            if data:
                with self.lock:
                    self.on_bytes(data)
            with self.lock:
                self.on_tick(time.monotonic())

    # --- for subclasses ---
    def on_bytes(self, data: bytes):
        """Bytes the driver wrote (called with self.lock held)."""

    def on_tick(self, now: float):
        """Called every TICK_S or so (with self.lock held)."""

    def on_replug(self):
        """The device was powered up again."""

    # --- lifetime ---
    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.unplug()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @staticmethod
    def wait_for(predicate, timeout: float, interval: float = 0.01) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(interval)
        return bool(predicate())
