"""Build hook for the compiled kernels of model.geometry; all other metadata lives in pyproject.toml."""

from __future__ import annotations

import sys

from setuptools import Extension, setup

# Bit-exact distances: no silent FMA contraction (see model/geometry/_fastgeom.c). MSVC does not
# contract under its default /fp:precise.
_FLAGS = [] if sys.platform == "win32" else ["-O2", "-std=c99", "-ffp-contract=off"]

setup(
    ext_modules=[
        Extension(
            "model.geometry._fastgeom",
            sources=["model/geometry/_fastgeom.c"],
            extra_compile_args=_FLAGS,
            # The package works without it (numpy fallback), so a machine without a C compiler can
            # still install placerec.
            optional=True,
        )
    ]
)
