"""`gpht stub`: placeholder until the MAVLink stub fleet lands."""

from __future__ import annotations


def add_parser(sub) -> None:  # replaced by the stub implementation
    p = sub.add_parser("stub", help="run a MAVLink stub vehicle fleet (not yet implemented)")
    p.set_defaults(func=lambda args: 1)
