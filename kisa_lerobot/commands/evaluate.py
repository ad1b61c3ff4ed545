"""``kisa-eval``: Table 1 (KISA vs UVD, KTS, FT-, raw similarity) and the Table-3 ablation, or with
``--test_roots`` the zero-shot transfer Table 2 and the horizon plot (Figure 5) over several splits.

    kisa-eval --train.dataset_root=outputs/playtable_demos/train \\
        --test_root=outputs/playtable_demos/test --output_dir=outputs/kisa/eval --seeds='[0,1,2]'
    kisa-eval --train.dataset_root=outputs/playtable_demos/train \\
        --test_roots='[L1=outputs/l1/test,L2=outputs/l2/test,L3=outputs/l3/test]' --output_dir=outputs/kisa/transfer

Writes table.md, table.csv, results.json, per-seed checkpoints and per-episode plots (see
``kisa_lerobot.pipeline.evaluation``), or table2.md / table2.csv, horizon.png / horizon.csv and
results.json (``kisa_lerobot.pipeline.transfer``).
"""

from kisa_lerobot.cli import command
from kisa_lerobot.pipeline.evaluation import EvalConfig, run_evaluation


@command("kisa-eval")
def main(cfg: EvalConfig) -> None:
    if cfg.test_roots:
        from kisa_lerobot.pipeline.transfer import run_transfer

        out = run_transfer(cfg)
        print((out["output_dir"] / "table2.md").read_text(encoding="utf-8"))
        print(f"tables and the horizon plot in {out['output_dir']}")
        return
    out = run_evaluation(cfg)
    print((out["output_dir"] / "table.md").read_text(encoding="utf-8"))
    print(f"tables and plots in {out['output_dir']}")


if __name__ == "__main__":
    main()
