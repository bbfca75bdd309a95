"""The ``badwam-bench`` command line, a thin layer over the stages (``commands`` holds the commands)."""

from badwam_bench.cli.commands import main

__all__ = ["main"]
