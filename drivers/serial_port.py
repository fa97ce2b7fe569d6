"""Raw serial lines: the one way the project sets up a tty (termios, the standard library), for the MAVLink link's
serial connections (drivers/mavlink/link.py), the Pelican driver (drivers/pelican/driver.py) and the simulated
AscTec AutoPilot's pseudo-terminal (sitl/pelican.py), and the rangefinder the companion reads itself
(drivers/rangefinder.py)."""

from __future__ import annotations

import asyncio
import os
import termios
import tty

BAUDS = {9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400, 57600: termios.B57600,
         115200: termios.B115200, 230400: termios.B230400, 460800: getattr(termios, "B460800", termios.B230400),
         921600: getattr(termios, "B921600", termios.B230400)}


def make_raw(fd: int, baud: int, local: bool = False) -> None:
    """``fd`` raw (8N1, no echo, no line editing) at ``baud`` both ways; with ``local`` also deaf to the modem lines
    and without RTS/CTS flow control (a bare TTL or USB cable). termios.error when ``fd`` is not a tty."""
    tty.setraw(fd)
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = BAUDS[baud]
    if local:
        attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def release(fd: int) -> None:
    """Stop reading ``fd`` through the event loop (if one runs) and close it: the end of every line opened here."""
    try:
        asyncio.get_running_loop().remove_reader(fd)
    except RuntimeError:
        pass
    os.close(fd)
