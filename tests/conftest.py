"""Shared test set-up: headless rendering everywhere."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


def pytest_collection_modifyitems(config, items) -> None:
    """The slow soak tests first, longest first (pytest-xdist hands out tests in this order).

    Each worker then starts on a soak and the short tests fill the gaps, instead of the longest
    soak running alone at the end of the suite. ``@pytest.mark.slow(seconds=...)`` gives a soak's
    rough duration, used for this order only.
    """
    items.sort(key=lambda item: -_expected_seconds(item))


def _expected_seconds(item) -> float:
    return max((mark.kwargs.get("seconds", 1.0) for mark in item.iter_markers("slow")), default=0.0)
