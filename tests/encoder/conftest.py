"""Encoder test fixtures (see `tiny_pretrain.py`)."""

from tiny_pretrain import _single_thread, trained_run  # noqa: F401
