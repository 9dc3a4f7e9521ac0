"""Placeholder command module: its owner replaces it (see runner/cli.py)."""


def register(subparsers) -> None:
    pass
