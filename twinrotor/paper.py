"""The published numbers of Abdelmaksoud, Mailah and Abdallah (2021), Tables 5-8.

Tables 5 (pitch) and 6 (yaw): settling time (s), overshoot (%), peak time (s) and steady-state
error for a 20 deg step, per scheme and disturbance. The paper gives no unit for the
steady-state error; its magnitudes (e.g. 2.2e-05 for PID-AFC under the sine) are those of an
error in radians at the end of the run, which is how they are compared here.

Tables 7 and 8: RMS body jerk (eq. 29) of PID without disturbance, PID with and PID-AFC-IL with
the pulsating (Table 7) and random (Table 8) disturbance; the text's headline improvements of
PID-AFC-IL over PID are (PID - IL) / PID of those RMS values: 54 % pitch and 19 % yaw under the
pulse, 60 % and 54 % under random noise. (The tables' own "Improvement Percentage" column is
(X - no-disturbance) / X, a different quantity.)
"""

__all__ = ["TABLE_5_6", "TABLE_7_8", "HEADLINE", "METRICS", "DISTURBANCES", "SCHEMES", "PAPER_CONFIG",
           "PAPER_VARIANTS"]

METRICS = ("settling_time", "overshoot", "peak_time", "steady_state_error")
DISTURBANCES = ("sine", "pulse", "random")
SCHEMES = ("pid", "pid-afc", "pid-afc-il", "pid-afc-fl", "st-pid-afc")

#: {axis: {disturbance: {scheme: (settling_time, overshoot, peak_time, steady_state_error)}}}
TABLE_5_6 = {
    "pitch": {
        "sine": {"pid": (29.4, 8.4, 26.7, 0.0022), "pid-afc": (3.9, 10.3, 1.1, 2.2e-05),
                 "pid-afc-il": (3.9, 9.7, 1.2, 1.7e-05), "pid-afc-fl": (3.8, 9.1, 1.2, 1.8e-05),
                 "st-pid-afc": (2.8, 17.8, 1.02, 1.2e-05)},
        "pulse": {"pid": (29.9, 13.3, 29.6, 0.0039), "pid-afc": (3.9, 10.3, 1.1, 7.1e-05),
                  "pid-afc-il": (3.9, 9.8, 1.2, 6.3e-05), "pid-afc-fl": (3.8, 9.1, 1.2, 6.4e-05),
                  "st-pid-afc": (2.8, 17.8, 1.03, 3.2e-05)},
        "random": {"pid": (29.9, 8.2, 19.9, 0.0085), "pid-afc": (3.9, 10.4, 1.1, 2.6e-04),
                   "pid-afc-il": (4.0, 9.8, 1.2, 2.5e-04), "pid-afc-fl": (3.8, 9.2, 1.1, 2.6e-04),
                   "st-pid-afc": (2.6, 15.3, 0.9, 4.6e-04)},
    },
    "yaw": {
        "sine": {"pid": (29.7, 35.01, 1.6, 6.4e-04), "pid-afc": (4.5, 13.5, 1.4, 5.4e-05),
                 "pid-afc-il": (4.6, 12.1, 1.6, 3.4e-05), "pid-afc-fl": (4.5, 11.6, 1.6, 3.7e-05),
                 "st-pid-afc": (2.1, 21.2, 0.9, 2.5e-05)},
        "pulse": {"pid": (29.9, 57.8, 1.6, 0.0014), "pid-afc": (4.5, 13.6, 1.4, 1.9e-04),
                  "pid-afc-il": (4.6, 12.1, 1.6, 1.4e-04), "pid-afc-fl": (4.5, 11.7, 1.5, 1.4e-04),
                  "st-pid-afc": (2.1, 21.2, 0.9, 1.05e-04)},
        "random": {"pid": (29.9, 24.9, 2.04, 0.0274), "pid-afc": (4.6, 13.5, 1.4, 3.9e-04),
                   "pid-afc-il": (4.6, 12.3, 1.6, 4.1e-04), "pid-afc-fl": (4.6, 11.9, 1.6, 4.3e-04),
                   "st-pid-afc": (2.1, 21.4, 0.8, 0.0016)},
    },
}

#: {disturbance: {case: (pitch RMS jerk, yaw RMS jerk)}}, cases "pid-none", "pid", "pid-afc-il".
TABLE_7_8 = {
    "pulse": {"pid-none": (11.344, 15.473), "pid": (86.767, 45.237), "pid-afc-il": (39.917, 36.652)},
    "random": {"pid-none": (11.344, 15.473), "pid": (91.29, 105.53), "pid-afc-il": (36.374, 48.197)},
}

#: The abstract's and section 4.2's improvement of PID-AFC-IL over PID (%), (pitch, yaw).
HEADLINE = {"pulse": (54.0, 19.0), "random": (60.0, 54.0)}


#: The configuration of the reproduction, ``Config.paper()`` and ``--config paper``: every choice
#: ``twinrotor reproduce`` makes where the paper is silent, at the values it fits (the report's
#: calibration sections show each fit and its residuals):
#:
#: - the disturbance injection gains, least squares on the PID rows of Tables 5-6 (N m per unit);
#: - the PID without the eq. (16) feed-forward (the PID rows fit it, cost 0.51 against 3.29);
#: - the AFC's estimated inertia, 1.625 times the effective inertia (PID-AFC rows);
#: - the learning law (PID-AFC-IL rows, per axis, per-sample phi and psi), IN kept <= 1.9 J;
#: - the self-tuner's upper Kp and Kd levels per axis (ST-PID-AFC rows);
#: - the body jerk band-limited at 20 Hz (``metrics.jerk_bandwidth``; the report shows the
#:   per-sample value too).
PAPER_CONFIG = {
    "disturbance.gain_pitch": 0.076076, "disturbance.gain_yaw": 0.062639,
    "pid.k_ff": 0.0,
    "afc.inertia_scale": 1.625,
    "il.phi_pitch": -5e-5, "il.psi_pitch": 1e-4, "il.phi_yaw": -4e-4, "il.psi_yaw": 2e-4,
    "il.in_max": 1.9,
    "st.kp_max_pitch": 0.9, "st.kd_max_pitch": 1.2, "st.kp_max_yaw": 2.6, "st.kd_max_yaw": 1.6,
    "metrics.jerk_bandwidth": 20.0,
}

#: Named variants of :data:`PAPER_CONFIG`: ``paper-il-phi0`` is the learning law without its P
#: term (phi = 0, psi = 1e-4 on both axes), with which the per-sample D term telescopes into a
#: map from the error to IN; ``paper-per-sample-jerk`` the paper's per-sample jerk.
PAPER_VARIANTS = {
    "paper-il-phi0": {**PAPER_CONFIG, "il.phi_pitch": 0.0, "il.phi_yaw": 0.0,
                      "il.psi_pitch": 1e-4, "il.psi_yaw": 1e-4},
    "paper-per-sample-jerk": {**PAPER_CONFIG, "metrics.jerk_bandwidth": 0.0},
}
