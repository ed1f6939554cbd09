"""Numpy-only RGB-D geometry shared by training and serving (never imports torch)."""
