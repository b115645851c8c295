"""The planner's C kernels (planner/_native.pyx, issue 22), built when the project installs.

Everything else about the package is in pyproject.toml.  The extension is optional: where
Cython or a C compiler is missing, or the build fails, the install goes on without it
(with a warning) and the planner runs its numba kernels instead (planner/_jit.py).
"""

from __future__ import annotations

import sys
from typing import Any

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

#: IEEE arithmetic as numba does it without fastmath: no contraction of a * b + c into an
#: FMA (which the host's -march could allow), no fast-math, no assumption of finite values.
FLAGS = ["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-finite-math-only"]


class OptionalBuildExt(build_ext):
    """build_ext that warns instead of failing: the numba kernels cover a missing module."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as error:  # any failure leaves the numba path
            _skipped(error)

    def build_extension(self, ext: Any) -> None:
        try:
            super().build_extension(ext)
        except Exception as error:
            _skipped(error)


def _skipped(error: BaseException) -> None:
    print(
        f"warning: planner._native (the C kernels) was not built ({error}); "
        "skycast will use its numba kernels",
        file=sys.stderr,
    )


def _extensions() -> list[Extension]:
    try:
        from Cython.Build import cythonize
    except ImportError:
        _skipped(ImportError("Cython is not installed"))
        return []
    ext = Extension("planner._native", ["planner/_native.pyx"], extra_compile_args=FLAGS)
    try:
        return list(cythonize([ext], compiler_directives={"language_level": 3}, quiet=True))
    except Exception as error:
        _skipped(error)
        return []


setup(ext_modules=_extensions(), cmdclass={"build_ext": OptionalBuildExt})
