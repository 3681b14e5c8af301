"""gcg_bench.build_check: bad hyperparameters refused before any run, cheaply. (The CLI's
one-line messages: test_bench_cli.py.)"""

from __future__ import annotations

import os
import subprocess
import sys


def test_check_build_builds_without_an_optimizer_and_leaves_the_random_streams():
    """gcg-bench's own process checks every (algo, env) before the pool starts: without the
    first optimizer's torch._dynamo import (seconds, which the workers preload), without drawing
    from the global random streams, and with SB3's annotations read whatever was resolved
    before. In a fresh process, where nothing imported or resolved them yet."""
    code = """if True:
        import random, sys
        import numpy as np, torch as th
        from gcg_bench.hyperparams import load_hyperparams
        from gcg_bench.build_check import check_build
        env_id = "GCGHallwayDiscrete-v0"
        algos = {a: load_hyperparams(a, env_id) for a in ("gcg", "dqn", "ppo")}
        random.seed(1); np.random.seed(1); th.manual_seed(1)
        before = random.random(), np.random.rand(), th.rand(1).item()
        random.seed(1); np.random.seed(1); th.manual_seed(1)
        try:  # SB3 accepts it and fails in learn(); first, before GCG's annotations resolve
            check_build("dqn", env_id, {**algos["dqn"], "learning_starts": "abc"})
        except ValueError as error:
            assert str(error) == (
                "dqn on GCGHallwayDiscrete-v0: learning_starts = 'abc' is not allowed: must be "
                "an integer"
            ), error
        else:
            raise AssertionError("learning_starts = 'abc' was accepted")
        random.seed(1); np.random.seed(1); th.manual_seed(1)
        for algo, hyperparams in algos.items():
            check_build(algo, env_id, hyperparams)
        assert (random.random(), np.random.rand(), th.rand(1).item()) == before
        assert "torch._dynamo" not in sys.modules, "an optimizer was built"
    """
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr
