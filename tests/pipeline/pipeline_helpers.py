"""Helpers shared by the pipeline tests (a uniquely named module: every test folder has a conftest.py,
so ``from conftest import ...`` would pick whichever folder's conftest was imported first)."""

from __future__ import annotations


def small_train_config(labelled_root, output_dir, cache_dir, steps=30, lr_schedule="constant", **kw):
    """A tiny KISA training with the paper's inputs and loss (one camera, no motion or state, history
    and reversal negatives), no early stopping, no augmented views and no offline refiner, so that every loss term runs; kisa-train's own
    defaults are tested through its command line (test_training.py)."""
    from kisa_lerobot.encoders.augment import AugmentConfig
    from kisa_lerobot.model.losses import LossConfig
    from kisa_lerobot.model.refiner import RefinerConfig
    from kisa_lerobot.pipeline.training import LoopConfig, TrainConfig

    loop = LoopConfig(
        steps=steps,
        batch_size=4,
        lr=3e-3,
        lr_schedule=lr_schedule,
        seed=0,
        val_every=10,
        save_every=1000,
        progress=False,
        patience=0,
    )
    base = dict(
        dataset_root=str(labelled_root),
        camera_key="observation.images.top",
        output_dir=str(output_dir),
        cache_dir=str(cache_dir),
        image_size=64,
        num_frames=None,
        num_layers=1,
        num_heads=2,
        width=32,
        dropout=0.0,
        val_fraction=0.25,
        motion=False,
        state_keys=None,
        loss=LossConfig(),
        refiner=RefinerConfig(enabled=False),
        augment=AugmentConfig(views=0),
        loop=loop,
        device="cpu",
    )
    base.update(kw)
    return TrainConfig(**base)
