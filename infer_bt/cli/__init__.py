"""The ``infer-bt`` command line: a package of thin commands by theme. Each command parses its options, calls one
library function and prints; the app, its consoles and the exit-code contract are in `app`, what commands share
in `inputs`. Importing a theme's module registers its commands, in the order ``--help`` lists them."""

# ruff: noqa: I001, F401  (the order of these imports is the order of the commands in --help)
from . import data, own_data, run, evaluate, campaign, train, calibrate, trees, bench
from .app import app, console, main, out
