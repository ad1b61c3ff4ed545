"""LCBC: a language-conditioned decision transformer as a LeRobot policy plugin.

LeRobot imports this distribution (its name starts with ``lerobot_policy_``), which registers
``--policy.type=lcbc``; the factory then finds ``modeling_lcbc.LCBCPolicy`` and
``processor_lcbc.make_lcbc_pre_post_processors`` by naming convention.
"""

from .configuration_lcbc import LCBCConfig
from .modeling_lcbc import LCBCPolicy
from .processor_lcbc import make_lcbc_pre_post_processors

__all__ = ["LCBCConfig", "LCBCPolicy", "make_lcbc_pre_post_processors"]
