"""What a Playtable dataset holds beside LeRobot's own files: its camera keys and meta files.

The demo generator writes them and the contact sheets, the held-out splits and the study read them;
keeping the names here lets those readers stay independent of the generator.
"""

STATIC_KEY = "observation.images.static"
GRIPPER_KEY = "observation.images.gripper"
EPISODES_META_FILE = "meta/playtable_episodes.json"
SCENE_META_FILE = "meta/playtable_scene.json"  # how the split was generated: variation, embodiment, ...
