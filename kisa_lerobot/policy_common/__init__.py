"""Code shared by the LCBC and LISA LeRobot policy plugins (``policies/lerobot_policy_*``).

Kept in the main package so both plugin distributions use one implementation of the frozen
instruction encoder, the causal decision transformer, the rollout history buffer and the
processor step that carries the annotation columns to ``forward``.
"""
