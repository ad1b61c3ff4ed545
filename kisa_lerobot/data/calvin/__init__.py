"""CALVIN's raw dataset in: reading its files (``raw``), cutting its annotated windows into
episodes (``episodes``) and writing a LeRobot dataset with ground-truth subtasks (``convert``)."""
