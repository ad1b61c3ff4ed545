"""``kisa-quickstart``: a short tour of the dataset layer on real files (``kisa_lerobot.data.quickstart``)."""

import json

from kisa_lerobot.cli import command
from kisa_lerobot.data.quickstart import QuickstartConfig, run


@command("kisa-quickstart")
def main(cfg: QuickstartConfig) -> None:
    summary = run(cfg)
    print("\n=== kisa-lerobot quickstart ===")
    print(f"synthetic source dataset : {summary['source']}")
    print(f"annotated copy           : {summary['annotated']}")
    print(
        f"episodes {summary['episodes']}, frames {summary['frames']}, segments {summary['segments']}, "
        f"keyframes {summary['keyframes']}; skills {summary['skills']}"
    )
    print(f"episode 0 task: {summary['episode0_task']!r}")
    for start, content in summary["episode0_subtasks"]:
        print(f"  active_at(frame {start:3d}) -> {content!r}")
    print(f"provenance: {json.dumps(summary['provenance'])}")
    print(
        f"round trip ground truth -> columns -> ground truth: identical ({summary['seconds']} s after imports)"
    )


if __name__ == "__main__":
    main()
