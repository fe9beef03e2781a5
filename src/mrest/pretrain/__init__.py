"""Pretraining of the ``mini`` VLM backend: corpus rendering, captions, contrastive training."""
