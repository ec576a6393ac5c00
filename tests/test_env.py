"""The steppable block-sorting environment follows the demonstrator's physics: replaying a recording's actions
from its first state gives its states back, and the demonstrations end in success."""

from __future__ import annotations

import numpy as np
import pytest

from itmcd_cli.sim import blocksort
from itmcd_cli.sim.env import BlockSortEnv


@pytest.mark.parametrize("scenario", ["red", "green-left", "blue-right", "red-held", "green-held"])
def test_environment_reproduces_the_demonstrators_recordings(scenario):
    for ep in blocksort.generate(scenario, 3, seed=11):
        s0 = ep.states[0]
        env = BlockSortEnv.from_conditions(scenario, s0[0:2], s0[2:4], s0[4:7])
        np.testing.assert_allclose(env.state, s0, atol=1e-12)
        held = []
        for t in range(len(ep.states) - 1):
            s = env.step(ep.actions[t])
            held.append(env.holding)
            np.testing.assert_allclose(s, ep.states[t + 1], atol=1e-12, err_msg=f"{ep.meta['id']} step {t}")
        assert any(held)  # the block was carried: the test exercises the attachment
        assert env.success and not env.timeout, ep.meta["id"]


def test_reset_draws_the_scenario():
    env = BlockSortEnv()
    for seed in range(20):
        s = env.reset("red-right", seed)
        assert s.shape == (11,) and s[2] >= 0.52 and blocksort.PICK_Y[0] <= s[3] <= blocksort.PICK_Y[1]
        assert np.argmax(s[4:7]) == 0 and env.in_start_area and not env.success
    s = env.reset("blue-held", 0)
    assert env.holding and np.linalg.norm(s[0:2] - s[2:4]) < 0.02
    np.testing.assert_array_equal(env.reset("green", 5), BlockSortEnv().reset("green", 5))


def test_wrong_bin_no_success_and_time_limit():
    env = BlockSortEnv(time_limit_s=3.0)
    env.reset("red-held", 0)
    # carry the block to the green bin, let go: sorted into the wrong bin
    target = np.array(blocksort.BIN_CENTRES["green"])
    for _ in range(20):
        env.step(np.r_[(target - env.e) / 4, 1.0])
    env.step(np.array([0.0, 0.0, 0.0]))
    assert env.bin == "green" and not env.sorted and not env.success
    while env.t < env.max_steps:
        env.step(np.zeros(3))
    assert env.timeout


def test_unknown_scenario():
    with pytest.raises(ValueError, match="unknown blocksort scenario"):
        BlockSortEnv().reset("purple", 0)
