import draccus

from kisa_lerobot.data.columns import SKILLS_META_FILE
from kisa_lerobot.data.quickstart import QuickstartConfig, run


def test_quickstart_builds_writes_and_rereads(tmp_path):
    cfg = draccus.parse(
        QuickstartConfig, args=[f"--output_dir={tmp_path / 'qs'}", "--num_episodes=2", "--seed=3"]
    )
    assert cfg.num_episodes == 2 and cfg.seed == 3
    summary = run(cfg)
    assert summary["episodes"] == 2 and summary["segments"] == 6 and summary["keyframes"] == 6
    assert (tmp_path / "qs" / "annotated" / SKILLS_META_FILE).is_file()
    # the subtasks LeRobot's renderer reports at each segment start are the chain instruction's parts
    parts = summary["episode0_task"].split(", then ")
    assert [content for _, content in summary["episode0_subtasks"]] == parts
    assert summary["provenance"]["annotator"] == "ground_truth"
    again = run(cfg)  # rerunning replaces both folders
    assert again["frames"] == summary["frames"]
