"""Plant-specific design recipes: the boiler-header and multi-boiler plants' controllers, built
on the generic methods of design/ (pid, lmi, mu, laguerre) and emitted as coefficient files.
Your own plant needs none of this: design/plant_pid.py, plant_lmi.py and the methods take its
plant file."""
