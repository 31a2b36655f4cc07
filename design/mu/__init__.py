"""Independent loop design by the mu interaction measure (thesis chapter 4).

Modules, in dependency order:

- ``structure``: uncertainty block structures (repeated complex scalars, full complex blocks).
- ``blocks``: loop blocks (which loops share one multivariable controller block).
- ``bounds``: the structured singular value, upper bound by D-scaling (a convex scaling
  iteration, or an LMI per frequency with cvxpy) and lower bound by power iteration, with the
  independent checks of an upper bound (scaling inequality, Perron bound).
- ``frequency``: frequency responses and small state-space helpers (continuous and discrete).
- ``approximation``: the (block) diagonal approximation Gtilde that keeps G's unstable poles.
- ``interaction``: E(jw), mu(E), gamma = ||E||_inf, RGA, the DIC test, c_H and the RHP
  zero-crossing bound.
- ``loop_design``: the independent SISO loop design with integral action on Gtilde's diagonal,
  iterated on c_H.
- ``block_design``: loops without integral action (when the bound forbids it) and multi-loop
  blocks: LQG with a static Youla parameter that places Htilde(0).
- ``certificate``: the discrete certificate recomputed from a (block) diagonal controller, with
  the steady-state offsets.
- ``centralized``: a full MIMO LQG controller with integral action (for comparisons).
- ``failure``: the linear loop-failure simulation (a loop's output frozen).
- ``emit``: an independent design as a coefficient file, its certificate rebuilt from the file
  (the boiler-header recipe is design/plants/boiler_mu.py).
"""
