"""``smcrt sim-plant SPEC``: run the plant simulator as its own process (``python -m sim_plant
SPEC`` is the same program), serving a simulated device over Modbus TCP and/or CAN."""

from __future__ import annotations


def register(sub) -> None:
    from sim_plant.cli import add_serve_arguments, run_serve

    p = sub.add_parser("sim-plant")
    add_serve_arguments(p)
    p.set_defaults(func=run_serve)
