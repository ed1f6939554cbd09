"""placerec.model: geometry (numpy only), dataset readers and generation, networks, training, export.

Importing this package imports nothing heavy: torch is only imported by the network modules.
"""
