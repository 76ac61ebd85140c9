"""The controllers as pure discrete steps in CasADi: PID and feed-forward (:mod:`.pid`), active
force control and its learning law (:mod:`.afc`), the fuzzy systems (:mod:`.fuzzy`) and the
paper's five schemes built from them (:mod:`.schemes`)."""
