"""The policy study of the paper's Table 4 on Playtable: rollouts of trained LeRobot checkpoints,
policy-data annotation (KISA, ground truth, a weak baseline), resumable stage bookkeeping and the
results table / plot. ``recipes/train_lisa_kisa.py`` strings these together into one command.

Heavy libraries (LeRobot, MuJoCo, torch models) are imported by the functions that need them.
"""
