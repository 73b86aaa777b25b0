"""Builds the optional C kernel of flow.py; everything else is in pyproject.toml.

optional=True: if the compiler is missing the install still succeeds and
flow.py uses its pure-Python step and trigger search (same results, slower).
-ffp-contract=off: no fused multiply-adds, so the C arithmetic rounds like
the Python it mirrors on every architecture.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("ppcnet._flowc", ["src/ppcnet/_flowc.c"],
                             extra_compile_args=["-O2", "-fno-fast-math", "-ffp-contract=off"], optional=True)])
