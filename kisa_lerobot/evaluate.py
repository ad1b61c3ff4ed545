"""``kisa-eval``: Table 1 (KISA vs UVD, KTS, FT-, raw similarity) and the Table-3 ablation.

    python -m kisa_lerobot.evaluate --train.dataset_root=outputs/playtable_demos/train \\
        --test_root=outputs/playtable_demos/test --output_dir=outputs/kisa/eval --seeds='[0,1,2]'

Writes table.md, table.csv, results.json, per-seed checkpoints and per-episode plots (see
``kisa_lerobot.pipeline.evaluation``).
"""

from kisa_lerobot.cli import command
from kisa_lerobot.pipeline.evaluation import EvalConfig, run_evaluation


@command("kisa-eval")
def main(cfg: EvalConfig) -> None:
    out = run_evaluation(cfg)
    print((out["output_dir"] / "table.md").read_text(encoding="utf-8"))
    print(f"tables and plots in {out['output_dir']}")


if __name__ == "__main__":
    main()
