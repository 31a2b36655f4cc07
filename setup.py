"""The compiled parts: the LTI and the Laguerre MPC controller steps, the fault detector's
cycle, the output limits, the receive table and the frame packer in C (why: the comment at the top of each runtime/_*.c). Everything else is declared in
pyproject.toml; setup.py only because setuptools' pyproject table for extension modules is
still experimental."""

import numpy
from setuptools import Extension, setup

_SHARED = ["runtime/_step_buffers.h"]  # buffer helpers every compiled part includes

setup(ext_modules=[
    Extension("runtime._lti_step", sources=["runtime/_lti_step.c"], include_dirs=[numpy.get_include()],
              depends=_SHARED),
    Extension("runtime._mpc_step", sources=["runtime/_mpc_step.c"], include_dirs=[numpy.get_include()],
              depends=_SHARED),
    Extension("runtime._detect", sources=["runtime/_detect.c"], include_dirs=[numpy.get_include()],
              depends=_SHARED),
    Extension("runtime._limits", sources=["runtime/_limits.c"], include_dirs=[numpy.get_include()],
              depends=_SHARED),
    Extension("runtime._receive", sources=["runtime/_receive.c"], include_dirs=[numpy.get_include()],
              depends=_SHARED),
    Extension("runtime._transmit", sources=["runtime/_transmit.c"], include_dirs=[numpy.get_include()],
              depends=_SHARED),
])
