"""CLI subcommands, one module each.

Every module here defines ``register(subparsers) -> None``, which adds its parser and sets
``func(args) -> int`` (the exit status) as a default. :mod:`cps_controller.cli.main` finds them all.
"""
