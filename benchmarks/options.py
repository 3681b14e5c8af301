"""Checks of command-line options shared by the benchmarks (no torch import, for start-up)."""

from __future__ import annotations

import argparse


def require_positive(
    parser: argparse.ArgumentParser, args: argparse.Namespace, names: tuple[str, ...]
) -> None:
    """Exit through ``parser.error`` naming the first of the integer options ``names`` below 1;
    an option left at a default of None (not given) is not checked."""
    for name in names:
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be a positive integer, got {value}")
