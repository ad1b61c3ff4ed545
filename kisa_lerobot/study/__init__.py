"""The policy study of the paper's Table 4 on Playtable: rollouts of trained LeRobot checkpoints,
policy-data annotation (KISA, ground truth, a weak baseline), resumable stage bookkeeping and the
results table / plot. ``pipeline.run`` strings the stages together, ``config`` holds the base config
and its presets, and ``recipes/train_lisa_kisa.py`` is their command line.

Heavy libraries (LeRobot, MuJoCo, torch models) are imported by the functions that need them.
"""
