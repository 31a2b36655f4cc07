"""The compiled parts: the LTI and the Laguerre MPC controller steps in C (why: the comments at
the top of runtime/_lti_step.c and runtime/_mpc_step.c). Everything else is declared in
pyproject.toml; setup.py only because setuptools' pyproject table for extension modules is
still experimental."""

import numpy
from setuptools import Extension, setup

_SHARED = ["runtime/_step_buffers.h"]  # buffer helpers both steps include

setup(ext_modules=[
    Extension("runtime._lti_step", sources=["runtime/_lti_step.c"], include_dirs=[numpy.get_include()],
              depends=_SHARED),
    Extension("runtime._mpc_step", sources=["runtime/_mpc_step.c"], include_dirs=[numpy.get_include()],
              depends=_SHARED),
])
