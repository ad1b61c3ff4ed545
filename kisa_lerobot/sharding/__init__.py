"""Sharded jobs over datatrove's executors (``jobs``) and the one datatrove step they run
(``datatrove_step``, kept apart so that datatrove, an optional dependency, is imported only by the
processes that run a step)."""
