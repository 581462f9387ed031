"""The ``infer-bt`` entry point: signal handlers first, then the command line.

SIGINT and SIGTERM are handled from the first instruction, before the command line, torch or a model is imported:
a signal during start-up ends the command with one line and exit 130 (SIGINT) or 143 (SIGTERM), and the
temporaries it had made are removed (`cli.main`). Once a mission runs, its own handler stops the robot and still
writes the summary.
"""

from __future__ import annotations

import signal


class Interrupted(KeyboardInterrupt):
    """A signal that ends the command; ``exit_code`` is the shell's 128 + the signal's number."""

    def __init__(self, signum: int):
        self.signum = signum
        self.exit_code = 128 + signum
        super().__init__(f"{'interrupted' if signum == signal.SIGINT else 'terminated'} ({signal.Signals(signum).name})")


_LAST: list[Interrupted] = []  # the signal that ended the command, for `cli.main` (typer returns it as exit 130)


def _raise(signum: int, frame: object) -> None:
    _LAST[:] = [Interrupted(signum)]
    raise _LAST[0]


def take_signal() -> Interrupted | None:
    """The signal that interrupted the command, once (None if none did, or it was already taken)."""
    return _LAST.pop() if _LAST else None


def install_handlers() -> None:
    """SIGINT and SIGTERM raise `Interrupted` (a KeyboardInterrupt: every loop that ends cleanly on Ctrl-C ends
    cleanly on either)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _raise)


def main() -> None:
    install_handlers()
    try:
        from .cli import main as cli_main
    except Interrupted as e:  # during the imports: nothing was made yet
        import sys

        sys.stderr.write(f"{e}: stopped while starting; nothing was written\n")
        sys.exit(e.exit_code)
    cli_main()


if __name__ == "__main__":  # python -m infer_bt.entry: run the package's module, whose signal record cli reads
    from infer_bt import entry

    entry.main()
