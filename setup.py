"""Builds the optional C kernels; everything else is in pyproject.toml.

_flowc: flow.py's step, trigger search, grid fill and telemetry, and
leader.next_crossing; _netc:
reference.py's event loop, over the ideal network and link models
(reference_compiled.py); _corec: node.FollowerCore's per-event methods
(node_compiled.py). All three include _flow_kernel.h. _textc: the event
log's reception lines (event_log._reception_lines). _auditc: the audit's
passes over a block of the grid (audit_compiled.py). optional=True: if the compiler is missing the
install still succeeds and the Python code runs instead (same results,
slower). -ffp-contract=off: no fused multiply-adds, so the C arithmetic
rounds like the Python it mirrors on every architecture.
"""

from setuptools import Extension, setup

FLAGS = ["-O2", "-fno-fast-math", "-ffp-contract=off"]
KERNEL = ["src/ppcnet/_flow_kernel.h"]

setup(ext_modules=[
    Extension("ppcnet._flowc", ["src/ppcnet/_flowc.c"], depends=KERNEL, extra_compile_args=FLAGS,
              optional=True),
    Extension("ppcnet._corec", ["src/ppcnet/_corec.c"], depends=KERNEL,
              extra_compile_args=FLAGS, optional=True),
    Extension("ppcnet._netc", ["src/ppcnet/_netc.c"], depends=KERNEL, extra_compile_args=FLAGS,
              optional=True),
    Extension("ppcnet._textc", ["src/ppcnet/_textc.c"], extra_compile_args=FLAGS, optional=True),
    Extension("ppcnet._auditc", ["src/ppcnet/_auditc.c"], extra_compile_args=FLAGS, optional=True),
])
