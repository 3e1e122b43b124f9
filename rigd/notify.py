"""systemd's notify protocol (sd_notify(3)): readiness and watchdog pings.

A datagram to the socket named by ``$NOTIFY_SOCKET``; a no-op when rigd
does not run under systemd. ``$WATCHDOG_USEC`` says how often systemd
expects a ping; the daemon's main loop pings at half that, and only while
it is healthy, so a wedged loop gets the unit restarted.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


def notify(*states: str) -> bool:
    """Send ``KEY=VALUE`` states (e.g. ``"READY=1"``, ``"WATCHDOG=1"``).

    Returns False if not under systemd or if the message could not be sent:
    the send never blocks and never raises, so a busy or vanished notify
    socket cannot wedge the daemon's main loop.
    """
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):  # abstract namespace
        address = "\0" + address[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            sock.setblocking(False)
            sock.connect(address)
            sock.send("\n".join(states).encode())
    except OSError as exc:
        log.debug("could not notify systemd (%s): %s", address, exc)
        return False
    return True


def watchdog_interval() -> float | None:
    """Seconds between pings (half of ``$WATCHDOG_USEC``), or None without a watchdog."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and int(pid) != os.getpid()):
        return None
    return int(usec) / 1e6 / 2
