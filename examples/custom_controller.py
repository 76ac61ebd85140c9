"""A controller of your own: PD on the measured rates, gravity feed-forward and an integral.

Run it with any command: ``twinrotor simulate --controller examples/custom_controller.py``,
``twinrotor sweep --controller examples/custom_controller.py,pid-afc``, ``twinrotor margins
--controller examples/custom_controller.py``, ``twinrotor bench --controller ...``.
"""

import casadi as ca

import twinrotor as tr


class PDGravityIntegral(tr.Scheme):
    name = "pd-ff-i"
    description = "PD on the rates + gravity feed-forward + integral (a user's example)"
    params = (*tr.axis_params("pdi.kp", (40.0, 50.0), "V/rad", "proportional gain", lo=0.0, tunable=True),
              *tr.axis_params("pdi.ki", (20.0, 25.0), "V/(rad s)", "integral gain", lo=0.0, tunable=True),
              *tr.axis_params("pdi.kd", (12.0, 20.0), "V s/rad", "rate gain", lo=0.0, tunable=True))
    state = tr.axis_states("ie", "rad s", "integral of the error")
    internals = (tr.Signal("u_ff", "V", "gravity feed-forward"),)

    def step(self, ctx):
        ie = ctx.state("ie") + ctx.e * ctx.dt          # forward-sum integral of e = r - y
        ctx.update("ie", ie)
        u_ff = ctx.nom.ff_gain * ca.cos(ctx.y[0])       # holds gravity (eq. 16 with k_ff = 1)
        ctx.log("u_ff", u_ff)
        u_pd = ctx.param("pdi.kp") * ctx.e - ctx.param("pdi.kd") * ctx.y[2:4]
        return u_pd + ctx.param("pdi.ki") * ie + ca.vertcat(u_ff, 0)


SCHEME = PDGravityIntegral()
