"""Independent loop design by the mu interaction measure (thesis chapter 4).

Modules, in dependency order:

- ``structure``: uncertainty block structures (repeated complex scalars, full complex blocks).
- ``bounds``: the structured singular value, upper bound by D-scaling (a convex scaling
  iteration, or an LMI per frequency with cvxpy) and lower bound by power iteration.
- ``frequency``: frequency responses and small state-space helpers (continuous and discrete).
- ``approximation``: the (block) diagonal approximation Gtilde that keeps G's unstable poles.
- ``interaction``: E(jw), mu(E), RGA, the DIC test, c_H and the RHP zero-crossing bound.
- ``loop_design``: the independent SISO loop design on Gtilde's diagonal, iterated on c_H.
- ``certificate``: the discrete certificate recomputed from a diagonal controller.
- ``centralized``: a full MIMO LQG controller with integral action (for comparisons).
- ``failure``: the linear loop-failure simulation (a loop's output frozen).
- ``emit``: an independent design as a coefficient file, its certificate rebuilt from the file
  (the boiler-header recipe is design/plants/boiler_mu.py).
"""
