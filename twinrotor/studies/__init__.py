"""Studies that answer one question each and write a report: the paper reproduced
(:mod:`.reproduce`), every scheme compared under the same tests (:mod:`.compare`), the AFC's
feasibility map on the rig (:mod:`.rig_study`, its report :mod:`.rig_report`), a constrained
controller against a PID of the same bandwidth (:mod:`.constraints`), and how much of a
disturbance reaches the angles, at what saturation (:mod:`.disturbance`)."""
