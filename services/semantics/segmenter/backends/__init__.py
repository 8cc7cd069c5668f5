"""Segmenter backends. Each module holds one backend; ``registry.BACKENDS`` names them."""
