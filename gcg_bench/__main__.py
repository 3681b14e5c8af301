"""``python -m gcg_bench`` is the ``gcg-bench`` command."""

from gcg_bench.cli import main

if __name__ == "__main__":  # not when a spawned worker imports this module as __mp_main__
    raise SystemExit(main())
