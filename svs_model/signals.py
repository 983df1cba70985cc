"""Signal handling in one place: install handlers for a block (main thread only), restore
them after, and the one way our long-running commands stop (exit 128 + the signal's
number, so ``finally`` blocks and atexit handlers run instead of the process dying mid-write)."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator

Handler = Callable[[int, object], None]


@contextlib.contextmanager
def handling_signals(handler: Handler, signals: tuple[str, ...]) -> Iterator[None]:
    """Within the block, ``handler(signum, frame)`` handles each of ``signals`` (names such
    as ``"SIGTERM"``; ones this platform lacks are skipped); the previous handlers come back
    after it. Python only lets the main thread install handlers: elsewhere this is a no-op."""
    previous: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for name in signals:
            if hasattr(signal, name):
                sig = getattr(signal, name)
                previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def exit_on_signals(signals: tuple[str, ...] = ("SIGTERM", "SIGHUP"),
                    exit_code: Callable[[int], int] | None = lambda signum: 128 + signum,
                    message: str | None = "stopping ({name})") -> contextlib.AbstractContextManager:
    """Within the block each of ``signals`` raises ``SystemExit(exit_code(signum))`` (default
    128 + number: 143 for SIGTERM, 129 for SIGHUP), or ``KeyboardInterrupt`` when
    ``exit_code`` is None (for code that already stops on Ctrl+C). ``message`` (with
    ``{name}``, e.g. SIGTERM) goes to stderr first; None prints nothing."""

    def handler(signum: int, _frame) -> None:
        name = signal.Signals(signum).name
        if message is not None:
            print(message.format(name=name), file=sys.stderr, flush=True)
        if exit_code is None:
            raise KeyboardInterrupt(name)
        raise SystemExit(exit_code(signum))

    return handling_signals(handler, signals)


def ignore_stop_signals(_worker_id: int = 0) -> None:
    """A DataLoader ``worker_init_fn``: the worker ignores SIGINT / SIGTERM. Ctrl+C or a
    ``kill`` of the process group reaches the workers too; were they to die first, the
    loader would raise "DataLoader worker ... killed by signal" before the main process
    saves its state. The main process stops them when its loader shuts down (and they
    exit on their own when it is gone)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
