"""Studies that answer one question each and write a report: the paper reproduced
(:mod:`.reproduce`), every scheme compared under the same tests (:mod:`.compare`), the AFC's
feasibility map on the rig (:mod:`.rig_study`, its report :mod:`.rig_report`), and a constrained
controller against a PID of the same bandwidth (:mod:`.constraints`)."""
