"""The compiled parts: the LTI and the Laguerre MPC controller steps, the fault detector's
cycle, the output limits, the receive table, the frame packer and the Zenoh bus's cycle
samples in C (why: the comment at the top of each runtime/_*.c). Everything else is declared in pyproject.toml; setup.py only because
setuptools' pyproject table for extension modules is still experimental."""

import numpy
from setuptools import Extension, setup

_SHARED = ["runtime/_step_buffers.h"]  # buffer helpers every compiled part includes
_PARTS = ("_lti_step", "_mpc_step", "_detect", "_limits", "_receive", "_transmit", "_cycle_sample")

setup(ext_modules=[Extension(f"runtime.{part}", sources=[f"runtime/{part}.c"], include_dirs=[numpy.get_include()],
                             depends=_SHARED) for part in _PARTS])
