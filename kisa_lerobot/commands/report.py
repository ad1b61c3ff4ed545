"""``kisa-report``: one self-contained HTML page to review an annotated LeRobot dataset.

    kisa-report --root=outputs/annotated --output=outputs/annotated_report.html \\
        [--ground_truth_root=outputs/playtable/test] [--episodes='[0,1,2]']

What the page shows and which datasets it reads: ``kisa_lerobot.reporting.build``.
"""

from kisa_lerobot.cli import command
from kisa_lerobot.reporting.build import ReportConfig, run


@command("kisa-report")
def main(cfg: ReportConfig) -> None:
    print(f"report: {run(cfg)}")


if __name__ == "__main__":
    main()
