"""Starting and stopping the viser server: the address and port checked first (one clear
message for each way they fail), Ctrl+C / SIGTERM / SIGHUP end the page cleanly, and the
explorer's temp folder is removed on every way out."""

from __future__ import annotations

import contextlib
import errno
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

from svs_model.errors import SVSError
from svs_model.signals import exit_on_signals

TEMP_PREFIX = "svs-view-"


def check_port_free(host: str, port: int) -> None:
    """SVSError naming the real problem when ``host``:``port`` cannot be bound: an address
    that is not valid, an address this machine does not have, or a port in use."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError, OverflowError, ValueError):
        raise SVSError(f"--host {host}: not a valid address or host name (e.g. 127.0.0.1, "
                       "0.0.0.0, localhost)") from None
    family, _, _, _, address = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind(address)
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise SVSError(f"port {port} on {host} is in use; pass another, e.g. "
                               f"--port {port + 1}") from None
            if e.errno == errno.EADDRNOTAVAIL:
                raise SVSError(f"--host {host}: this machine has no such address (give one of "
                               "its own, e.g. 127.0.0.1, or 0.0.0.0 for all)") from None
            if e.errno == errno.EACCES:
                raise SVSError(f"port {port} on {host}: permission denied (ports below 1024 "
                               "need root; pass e.g. --port 8080)") from None
            raise SVSError(f"--host {host} --port {port}: cannot listen there "
                           f"({e.strerror or e})") from None


def start_server(host: str = "127.0.0.1", port: int = 8080):
    """A ViserServer bound to exactly ``host``:``port`` (viser itself would silently move on)."""
    import viser

    check_port_free(host, port)
    server = viser.ViserServer(host=host, port=port, verbose=False)
    if server.get_port() != port:
        server.stop()
        raise SVSError(f"port {port} on {host} is in use; pass another, e.g. --port {port + 1}")
    return server


def make_temp_dir() -> Path:
    """A private ``svs-view-*`` folder (uploaded calibrations, downloads being written)."""
    return Path(tempfile.mkdtemp(prefix=TEMP_PREFIX))


def stop_on_signals() -> contextlib.AbstractContextManager:
    """SIGTERM and SIGHUP raise KeyboardInterrupt inside the block (as Ctrl+C does), so the
    ``finally`` clauses around it run and the process exits instead of dying mid-write."""
    return exit_on_signals(("SIGTERM", "SIGHUP"), exit_code=None, message=None)


def serve_forever(server, temp_dirs: tuple[Path, ...] = ()) -> None:
    """Block until Ctrl+C, SIGTERM or SIGHUP; then stop the server and remove ``temp_dirs``."""
    try:
        with stop_on_signals():
            while True:
                time.sleep(1.0)
    except KeyboardInterrupt:
        print("stopping viser", file=sys.stderr)
    finally:
        server.stop()
        for d in temp_dirs:
            shutil.rmtree(d, ignore_errors=True)
