"""How the command line answers SIGINT and SIGTERM.

`install_handlers` runs first of all (`entry.main`), before the command line, torch or a model is imported.
Until a command's work can stop cleanly, a signal ends the command at once (`_exit_now`): one line, the temporaries it
made removed, exit 130 (SIGINT) or 143 (SIGTERM). The handler never raises: an exception raised from a signal
handler while torch's C++ code runs (its imports, a model load) passes through pybind11 and aborts the process.
Work that stops cleanly (a mission's tick loop, a collection between episodes) runs inside `graceful`: there Ctrl-C
is a KeyboardInterrupt and SIGTERM calls its stop function, so the robot is stopped and the summary written.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from typing import Callable, Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _reason(signum: int) -> str:
    return f"{'interrupted' if signum == signal.SIGINT else 'terminated'} ({signal.Signals(signum).name})"


def _exit_now(signum: int, frame: object) -> None:
    """End the command: remove its temporaries (if it has made any), say why in one line, exit 128 + signum."""
    try:
        # never imported here (an import may hold the import lock); it may be half imported, and this never raises
        discard = getattr(sys.modules.get("infer_bt.output_files"), "discard_temporaries", None)
        if discard is not None:
            discard()
        os.write(2, f"{_reason(signum)}: stopped before the work was done; unfinished outputs were removed\n".encode())
    finally:
        os._exit(128 + signum)


def install_handlers() -> None:
    """SIGINT and SIGTERM end the command at once (`_exit_now`), outside `graceful` work."""
    for sig in SIGNALS:
        signal.signal(sig, _exit_now)


@contextlib.contextmanager
def graceful(stop: Callable[[str], None] | None = None) -> Iterator[None]:
    """Work that ends cleanly on a signal: Ctrl-C raises KeyboardInterrupt, and SIGTERM calls ``stop(reason)`` (a
    runner's `request_stop`), else raises KeyboardInterrupt too. The handlers before are restored after."""
    def on_term(signum: int, frame: object) -> None:
        if stop is None:
            raise KeyboardInterrupt(_reason(signum))
        stop(_reason(signum))

    try:
        before = [signal.getsignal(sig) for sig in SIGNALS]
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        for sig, handler in zip(SIGNALS, before):
            signal.signal(sig, handler)
