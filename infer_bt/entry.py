"""The ``infer-bt`` entry point: the signal handlers first (`signals.install_handlers`), then the command line."""

from __future__ import annotations


def main() -> None:
    from .signals import install_handlers

    install_handlers()  # before torch, a model or the command line is imported
    from .cli import main as cli_main

    cli_main()


if __name__ == "__main__":  # python -m infer_bt.entry
    main()
