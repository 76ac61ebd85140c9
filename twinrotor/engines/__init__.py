"""The engines that run the loop: one run with its warnings (:mod:`.run`, the public
``twinrotor.simulate``), many scenarios at once (:mod:`.sweep`), parameters optimised through
the compiled loop (:mod:`.tune`) and the loop's speed measured (:mod:`.bench`)."""
