"""Views of a run that move: the helicopter in 3-D beside its traces (:mod:`twinrotor.viz.animate`)."""
