"""Shared test set-up: headless rendering everywhere."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


def pytest_collection_modifyitems(config, items) -> None:
    """The slow soak tests first, longest first.

    pytest-xdist queues tests in this order, and with ``--dist worksteal`` (pyproject) an idle
    worker takes queued tests, soaks included, from a busy one: so no soak of minutes starts near
    the end of the suite while the other worker waits. ``@pytest.mark.slow(seconds=...)`` gives a
    soak's rough duration, used for this order only.
    """
    items.sort(key=lambda item: -_expected_seconds(item))


def _expected_seconds(item) -> float:
    marker = item.get_closest_marker("slow")
    return 0.0 if marker is None else marker.kwargs.get("seconds", 1.0)
