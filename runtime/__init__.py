"""fieldloop runtime: a fixed-rate executor in the style of embedded firmware.

Layers (ros2_control style): the cycle manager (:mod:`runtime.executor`) runs
read -> update -> write; controller kernels (:mod:`runtime.lti`) and output conditioning
(:mod:`runtime.limits`) are pure and allocation-free after construction; I/O adapters
(:mod:`runtime.can_io`) are the only code that touches a bus. The runtime never imports
design/ or cvxpy: coefficient files (:mod:`protocol.coefficients`) are its only input.
"""
