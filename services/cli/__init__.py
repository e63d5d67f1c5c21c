"""The ``swarm`` command line: ``registry`` holds the subcommand registry and ``main``; each
other module is one command group (``battle``: replay, battle; ``train``; ``serve``;
``client``: submit, runs, status, watch, scale, stop, ...)."""

from services.cli.registry import build_parser, main

__all__ = ["build_parser", "main"]
