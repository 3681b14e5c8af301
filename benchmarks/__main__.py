"""``python -m benchmarks`` is the ``gcg-bench`` command."""

from benchmarks.cli import main

raise SystemExit(main())
