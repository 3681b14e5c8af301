"""The entry point of my_bench: gcg-bench registers ``ALGORITHM`` under the entry's name."""

from __future__ import annotations

from pathlib import Path

from gcg_bench.registry import AlgoSpec

ALGORITHM = AlgoSpec(
    name="my-a2c",
    cls="my_bench.algo:MyA2C",
    fixed={},
    actions=frozenset({"discrete", "continuous", "speed"}),
    description="MyA2C (my_bench): SB3's A2C as an example of an algorithm of one's own",
    hyperparams=str(Path(__file__).with_name("my_a2c.yml")),
)
