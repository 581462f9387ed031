"""The ``infer-bt`` application: the Typer app, its two consoles, one-line messages and the exit-code contract.

Exit codes (contract): 0 done (a mission that ended in collision or help_requested is still a finished run),
2 bad input (one line naming file, line and field), 1 internal error.
"""

from __future__ import annotations

import sys
from typing import NoReturn

import typer
from rich.console import Console
from rich.text import Text
from typer.exceptions import TyperException

from ..data.episodes import DatasetError
from ..output_files import discard_temporaries
from ..specfile import SpecError, printable

app = typer.Typer(
    help="InFeR failure-resilient visual navigation: simulator, policy, behaviour-tree executive.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(help="Benchmarks: print a table, or one JSON object with --json. They never fail on a number.",
                        no_args_is_help=True)
app.add_typer(bench_app, name="bench")
console = Console(stderr=True)
out = Console() if sys.stdout.isatty() else Console(width=160)  # piped to a file: tables are not squeezed to 80 columns


def say(line: str, style: str | None = None, prefix: str = "") -> None:
    """One line on stderr, printed literally: file names and messages may hold ``[``, ``:name:`` or markup, and
    their control characters (NUL, terminal escapes) are shown escaped, never sent raw."""
    console.print(Text.assemble((prefix, style or ""), printable(line)), highlight=False, soft_wrap=True, emoji=False)


def show(line: str) -> None:
    """One line on stdout, printed literally with control characters escaped (names from files and the user)."""
    out.print(Text(printable(line)), highlight=False, soft_wrap=True, emoji=False)


def bad_input(msg: str) -> NoReturn:
    """Bad input: one line (the file or option first, as every `SpecError` prints) and exit 2."""
    say(msg)
    raise typer.Exit(2)


def stopped(e: KeyboardInterrupt) -> None:
    """Ctrl-C outside work that stops cleanly, with no handler of `infer_bt.signals` (the CLI called from Python): one
    line, the temporaries removed, exit 130."""
    discard_temporaries()
    say(f"{e or 'interrupted (SIGINT)'}: stopped; unfinished outputs were removed", "red")
    sys.exit(130)


def main() -> None:
    """The command line: exit 0 done, 2 bad input (one line), 1 internal error (one line), 130 interrupted (the
    console script's own handlers, `infer_bt.signals`, end a command that a signal stops before its work can stop
    cleanly: exit 130 or 143)."""
    try:
        rc = app(standalone_mode=False)  # returns an Exit's code instead of raising it in this mode
        sys.exit(rc if isinstance(rc, int) else 0)
    except (SpecError, DatasetError) as e:
        say(str(e))
        sys.exit(2)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        sys.exit(130)
    except TyperException as e:  # usage errors: an unknown option, a missing argument, a bad value
        ctx = getattr(e, "ctx", None)
        command = ctx.command_path if ctx is not None else "infer-bt"
        say(f"{command}: {e.format_message()} (see {command} --help)", "red", "usage error: ")
        sys.exit(getattr(e, "exit_code", 2) or 2)
    except SystemExit:
        raise
    except KeyboardInterrupt as e:
        stopped(e)
    except Exception as e:  # noqa: BLE001 - the contract: internal errors are exit 1 with one line
        first = (str(e).splitlines() or [""])[0]
        say(f"{type(e).__name__}: {first}", "red", "internal error: ")
        sys.exit(1)
