"""The ``cell`` command line: argument handling and printing only. Each module holds one
command group; importing this package registers them all on :data:`cell.cli.app.app`."""

import importlib

from cell.cli.app import app, main

#: the command modules, in the order ``cell --help`` lists their commands
COMMAND_MODULES = ("run", "serve", "calibrate", "estimate", "logs", "fleet", "recipes", "bench")
for _name in COMMAND_MODULES:
    importlib.import_module(f"cell.cli.{_name}")

__all__ = ["app", "main"]
