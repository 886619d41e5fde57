"""sim/: the MuJoCo Warp Panda tabletop (model, physics, batched env, tasks, expert, datasets, rollouts)."""
