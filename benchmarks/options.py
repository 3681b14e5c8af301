"""Checks of command-line options shared by the benchmarks (no torch import, for start-up)."""

from __future__ import annotations

import argparse
from pathlib import Path


def require_positive(
    parser: argparse.ArgumentParser, args: argparse.Namespace, names: tuple[str, ...]
) -> None:
    """Exit through ``parser.error`` naming the first of the integer options ``names`` below 1;
    an option left at a default of None (not given) is not checked."""
    for name in names:
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be a positive integer, got {value}")


def add_rnn_units_option(parser: argparse.ArgumentParser) -> None:
    """``--rnn-units``, GCGPolicy's LSTM size (default None: GCGPolicy's); check it with
    :func:`require_positive`."""
    parser.add_argument(
        "--rnn-units",
        type=int,
        help="LSTM hidden size (GCGPolicy's rnn_units; default: GCGPolicy's, the paper's 64)",
    )


def add_episode_options(parser: argparse.ArgumentParser) -> None:
    """The options of the benchmarks that drive fixed evaluation episodes: ``--env``,
    ``--episodes``, ``--eval-seed``, ``--threads`` and ``--json``; check them with
    :func:`require_positive` on ``("episodes", "threads")``."""
    parser.add_argument("--env", default="GCGHallway-v0")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--eval-seed", type=int, default=10_000, help="episode i: seed + i")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--json", type=Path, help="also write the results here")
