"""Fake devices for driver tests: they speak the real protocols byte for byte on pseudo-terminals.

A driver under test opens the fake's path exactly as it opens /dev/ttyUSB0 on
the robot; nothing in the driver knows it is talking to a fake.
"""
