"""Training of the CSCPR model (issue 5): frame tables over built datasets, cached pyramids, sampling,
hard-negative mining, losses, the joint and two-stage recipes, checkpoints and logs.

Imports torch; serving never imports this package.
"""
