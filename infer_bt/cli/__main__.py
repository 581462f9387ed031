"""``python -m infer_bt.cli``: the command line, as the ``infer-bt`` console script runs it (without its early signal
handlers)."""

from .app import main

main()
