"""Baselines of the paper's Table 1 on the same frozen embeddings as KISA; each returns a
``kisa_lerobot.model.inference.Segmentation`` so that metrics and writers treat them alike."""
