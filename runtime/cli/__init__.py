"""The ``smcrt`` command line: one module per command group, each with ``register(subparsers)``,
named with its commands in :data:`runtime.cli.main.COMMANDS`."""
