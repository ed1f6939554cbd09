"""Torch building blocks of the PoCo encoder (spec section 3): PCF layers, reducers, context clusters."""
