"""LISA: a hierarchical skill-conditioned decision transformer as a LeRobot policy plugin.

LeRobot imports this distribution (its name starts with ``lerobot_policy_``), which registers
``--policy.type=lisa``; the factory then finds ``modeling_lisa.LISAPolicy`` and
``processor_lisa.make_lisa_pre_post_processors`` by naming convention. Importing the processor
module also registers the ``kisa_skill_annotation_lookup`` processor step, which a saved
preprocessor needs when it is reloaded.
"""

from .configuration_lisa import LISAConfig
from .modeling_lisa import LISAPolicy
from .processor_lisa import make_lisa_pre_post_processors

__all__ = ["LISAConfig", "LISAPolicy", "make_lisa_pre_post_processors"]
