"""The `jaxnav` command line."""

from jaxnav.cli._main import main as main

__all__ = ["main"]
