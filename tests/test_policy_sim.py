"""The slow end-to-end learning check: a Stage-1 policy trained on expert demos at a few conditions
succeeds closed loop at those conditions (the test may import sim/; policies/ may not).

The demos use the default sigma = 0.5: with sigma = 0 every repeat is the same trajectory and the
policy meets its first off-demo state unprepared (measured: 3/16 at sigma 0 against 10/16)."""

import numpy as np
import pytest
import torch

from policies import ChunkDataset, PolicyConfig, TrainConfig, steps_for_epochs, train
from sim.dataset import collect
from sim.env import ACTION_UNITS, OBS_DIM, OBS_UNITS, ROTATION_ACTIONS
from sim.evaluate import evaluate

CONDITIONS = np.array([[0.50, -0.05], [0.60, 0.05]])


@pytest.mark.slow
def test_stage1_policy_succeeds_where_it_was_shown():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    demos = collect("stack", np.repeat(CONDITIONS, 4, axis=0), 0.5, seed=0)
    obs, acts = zip(*[(torch.from_numpy(o), torch.from_numpy(a)) for o, a in demos.episodes()])
    data = ChunkDataset.from_episodes(list(obs), list(acts), horizon=16)
    # The trial's recipe (workers.sim_cohort.policy_config, TrialSpec's defaults), spelled out
    # because this test runs the policies package on its own.
    cfg = PolicyConfig(
        obs_dim=OBS_DIM, noise_scale=0.0, obs_units=OBS_UNITS, action_units=ACTION_UNITS,
        held_actions=ROTATION_ACTIONS,
    )  # fmt: skip
    tc = TrainConfig(steps=steps_for_epochs(200, len(data), 256, 500))
    policy = train(cfg, tc, data, seed=0).policy
    gen = torch.Generator().manual_seed(0)

    def act(o):
        return policy.ensemble.predict_action_chunk(o[None], generator=gen)[0]

    res = evaluate(act, "stack", conditions=np.repeat(CONDITIONS, 8, axis=0), actions_per_chunk=8)
    # The credibility gate's bar: the expert succeeds at both conditions.
    assert res.rate >= 0.9, res.success
