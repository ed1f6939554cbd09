"""Dataset readers (``sources``) and the overlap-based dataset generator."""
