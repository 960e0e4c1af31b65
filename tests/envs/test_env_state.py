"""get_state/set_state: a task restored into another instance steps exactly as the original (exact resume)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.parametrize("fixture", ["walk_ms", "exo_myo"])
def test_a_restored_task_steps_exactly_as_the_original(fixture, request):
    from mshuman.errors import MshumanError

    env = request.getfixturevalue(fixture).unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    actions = rng.random((16, env.action_space.shape[0])).astype(env.action_space.dtype)
    for a in actions[:6]:
        env.step(a)
    state = env.get_state()
    after = [env.step(a) for a in actions[6:]]
    env.reset(seed=99)  # another episode with other draws, then back to the saved one
    for a in actions[:3]:
        env.step(a)
    env.set_state(state)
    again = [env.step(a) for a in actions[6:]]
    for (o1, r1, t1, tr1, _), (o2, r2, t2, tr2, _) in zip(after, again):
        assert np.array_equal(o1, o2) and r1 == r2 and (t1, tr1) == (t2, tr2)
    with pytest.raises(MshumanError, match="another model"):
        env.set_state({**state, "mj": state["mj"][:-1]})
