"""The paper's policy study (Table 4) on Playtable, end to end, in one command:

    bash .ci/uv run python recipes/train_lisa_kisa.py --preset quick   # the README's main job
    bash .ci/uv run python recipes/train_lisa_kisa.py --preset standard  # 3 seeds, the paper's setting, ~2 h
    bash .ci/uv run python recipes/train_lisa_kisa.py --preset full    # paper-like counts (GPU if present)
    bash .ci/uv run python recipes/train_lisa_kisa.py --preset quick --policy_steps=300 --eval_chains=50

Playtable demos -> KISA -> the policy demos labelled by KISA, the oracle and a weak annotator ->
LCBC, LISA, LISA+weak, LISA+KISA, LISA+GT (standard: LISA+weak and LISA+KISA labelled from the whole
library, the paper's setting, instead; full: both settings) with ``lerobot-train`` -> CALVIN's protocol on the same
chains -> ``<output_dir>/results/results.{md,csv,png}``. Stages are resumable and refuse to mix
configs. The stages live in ``kisa_lerobot.study.pipeline``, the presets and every flag in
``kisa_lerobot.study.config`` (``--help`` lists them).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering
os.environ.setdefault("HF_HUB_OFFLINE", "1")  # everything is local; never wait on the hub

from kisa_lerobot.cli import command  # noqa: E402
from kisa_lerobot.study.config import StudyConfig  # noqa: E402


@command("train_lisa_kisa.py")
def main(cfg: StudyConfig) -> None:
    from kisa_lerobot.study.pipeline import run

    run(cfg)


if __name__ == "__main__":
    main()
