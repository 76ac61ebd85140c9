"""Pictures of runs and studies: the PNG figures (:mod:`twinrotor.viz.plots`) and the helicopter
in 3-D beside its traces (:mod:`twinrotor.viz.animate`)."""
