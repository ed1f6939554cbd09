"""Build hook for the compiled kernels of model.geometry; all other metadata lives in pyproject.toml."""

from __future__ import annotations

import sys

from setuptools import Extension, setup

# The kernels round exactly like numpy's element-wise ufuncs (IEEE-754, one rounding per operation), so
# no silent FMA contraction (see model/geometry/_fastgeom.c and _fastcloud.c). MSVC does not contract
# under its default /fp:precise.
_FLAGS = [] if sys.platform == "win32" else ["-O2", "-std=c99", "-ffp-contract=off"]

setup(
    ext_modules=[
        Extension(
            f"model.geometry.{name}",
            sources=[f"model/geometry/{name}.c"],
            extra_compile_args=_FLAGS,
            # The package works without them (the numpy path gives the same FPS levels and kNN tables,
            # normals within rounding), so a machine without a C compiler still installs placerec;
            # kernels_in_use() in model/geometry/fastgeom.py says which path runs.
            optional=True,
        )
        for name in ("_fastgeom", "_fastcloud")
    ]
)
