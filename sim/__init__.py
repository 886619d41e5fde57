"""sim/: the MuJoCo Warp Panda tabletop (model, batched env, tasks, regions, layouts, expert, datasets)."""
