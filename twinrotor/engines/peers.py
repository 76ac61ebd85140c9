"""The closed loop in numba and in JAX, for ``twinrotor bench --peers``: how the compiled loop
compares with the usual ways of writing a fast simulation in Python.

Both are the loop of :data:`twinrotor.engines.bench.HAND_C` (PID-AFC, or PID-AFC-IL with the
learning law; RK4 plant, the MINSTD random disturbance; no metrics), written from the same
equations, operation for operation, and read the same parameter vector
(:func:`twinrotor.engines.bench.hand_parameters`), whose entries ``index`` names
(:func:`twinrotor.engines.bench.hand_index`):

- :func:`numba_loop`: ``numba.njit(parallel=True)``, the scenarios in a ``prange`` over all
  cores, each scenario's state in scalars;
- :func:`jax_loop`: one scenario's step in ``jax.lax.scan`` over the samples, ``jax.vmap`` over
  the scenarios, jit-compiled for the CPU in double precision (``jax_enable_x64``).

They need the optional extra ``peers`` (``pip install 'twinrotor[peers]'``: numba, jax,
jaxlib); without it :func:`available` says which is missing and the bench leaves them out.
Their final plant states agree with the compiled loop's to about 1e-12 (the bench checks 1e-9).
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["numba_loop", "jax_loop", "compiled_peer", "available", "PEERS"]

#: The peers, in the order the bench runs them.
PEERS = ("numba", "jax")


def available() -> dict:
    """``{peer: None if importable, else the reason}`` for :data:`PEERS`."""
    out = {}
    for name, mod in (("numba", "numba"), ("jax", "jax")):
        try:
            __import__(mod)
            out[name] = None
        except ImportError as exc:  # the optional extra is not installed
            out[name] = f"{mod} is not installed ({exc}): pip install 'twinrotor[peers]'"
    return out


def numba_loop(p: np.ndarray, seeds: np.ndarray, index: dict) -> np.ndarray:
    """Final plant states (n, 4) of the loop for the parameter vector ``p`` (its entries named
    by ``index``) and the generator states ``seeds`` (n,), one scenario per iteration of a
    ``prange`` over all cores."""
    X = np.empty((len(seeds), 4))
    _numba_kernel(tuple(index.items()))(np.ascontiguousarray(p, dtype=np.float64),
                                        np.ascontiguousarray(seeds, dtype=np.int64), X)
    return X


def jax_loop(p: np.ndarray, seeds: np.ndarray, index: dict) -> np.ndarray:
    """Final plant states (n, 4) of the loop, ``lax.scan`` over the samples and ``vmap`` over
    the scenarios (the parameters and the number of samples are compiled in)."""
    jnp = _jax_numpy()
    run = _jax_kernel(tuple(float(v) for v in p), tuple(index.items()))
    return np.asarray(run(jnp.asarray(np.asarray(seeds, dtype=np.int64))))


def _jax_numpy():
    """``jax.numpy`` in double precision (``jax_enable_x64`` set before any array is made: the
    generator's states are 64-bit integers)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    return jnp


def compiled_peer(name: str, p: np.ndarray, seeds: np.ndarray, index: dict):
    """A function of no argument that runs peer ``name`` (:data:`PEERS`) on ``p`` and ``seeds``
    and returns its final states, compiled before it is returned (numba's JIT by a run of one
    scenario, JAX's by lowering for these shapes), so that timing it times the loop alone."""
    if name == "numba":
        numba_loop(p, seeds[:1], index)
        return lambda: numba_loop(p, seeds, index)
    if name == "jax":
        s = _jax_numpy().asarray(np.asarray(seeds, dtype=np.int64))
        run = _jax_kernel(tuple(float(v) for v in p), tuple(index.items())).lower(s).compile()
        return lambda: np.asarray(run(s))
    raise ValueError(f"unknown peer {name!r}; valid: {', '.join(PEERS)}")


@functools.lru_cache(maxsize=4)
def _numba_kernel(index: tuple):
    import numba

    I = dict(index)
    DT, N, M, L, G, JP, JY = (I[k] for k in ("DT", "N", "M", "L", "G", "JP", "JY"))
    KPP, KPY, KYP, KYY, DP, DY = (I[k] for k in ("KPP", "KPY", "KYP", "KYY", "DP", "DY"))
    UP, UY, KI00, KI01, KI10, KI11 = (I[k] for k in ("UP", "UY", "KI00", "KI01", "KI10", "KI11"))
    KFF, IN0P, IN0Y, LOP, HIP, LOY, HIY = (I[k] for k in ("KFF", "IN0P", "IN0Y", "LOP", "HIP",
                                                        "LOY", "HIY"))
    PHIP, PHIY, PSIP, PSIY = (I[k] for k in ("PHIP", "PHIY", "PSIP", "PSIY"))
    KP0, KP1, KIP, KIY, KDP, KDY = (I[k] for k in ("KPP_", "KPY_", "KIP", "KIY", "KDP", "KDY"))
    GP, GY, RP, RY, NHOLD, RLO, RHI = (I[k] for k in ("GP", "GY", "RP", "RY", "NHOLD", "RLO",
                                                      "RHI"))
    TH0, PS0, TRIM, UFF0, SUB, KNPP, KNYP = (I[k] for k in ("TH0", "PS0", "TRIM", "UFF0", "SUB",
                                                          "KNPP", "KNYP"))
    WFP, WFY, STOPE, STOPT, LEARN, RANDOM = (I[k] for k in ("WFP", "WFY", "STOPE", "STOPT",
                                                          "LEARN", "RANDOM"))

    @numba.njit(inline="always")
    def rhs(p, x0, x1, x2, x3, u0, u1, d0, d1):
        s, c, ml2 = np.sin(x0), np.cos(x0), p[M] * p[L] * p[L]
        k2 = (p[KPP] * u0 + p[KPY] * u1 + d0 - p[DP] * x2 - ml2 * x3 * x3 * s * c
              - p[M] * p[G] * p[L] * c) / p[JP]
        k3 = ((p[KYP] * u0 + p[KYY] * u1 + d1 - p[DY] * x3 + 2.0 * ml2 * s * c * x2 * x3)
              / (p[JY] + ml2 * c * c))
        return x2, x3, k2, k3

    @numba.njit(parallel=True)
    def run(p, seeds, X):
        dt, n, nhold = p[DT], int(p[N]), int(p[NHOLD])
        for sc in numba.prange(seeds.shape[0]):
            rng, v = seeds[sc], 0.0
            x0, x1, x2, x3 = p[TH0], p[PS0], 0.0, 0.0
            in0, in1, i0, i1 = p[IN0P], p[IN0Y], 0.0, 0.0
            ep0, ep1, wp0, wp1 = p[RP] - x0, p[RY] - x1, 0.0, 0.0
            up0, up1, uffp = p[KI00] * p[TRIM], p[KI10] * p[TRIM], p[UFF0]
            act0, act1 = True, True
            for k in range(n):
                t, e0, e1 = k * dt, p[RP] - x0, p[RY] - x1
                i0 += e0 * dt
                i1 += e1 * dt
                upid0 = p[KP0] * e0 + p[KIP] * i0 + p[KDP] * (e0 - ep0) / dt
                upid1 = p[KP1] * e1 + p[KIY] * i1 + p[KDY] * (e1 - ep1) / dt
                uff = p[KFF] * np.cos(x0)
                a0, a1 = (x2 - wp0) / dt, (x3 - wp1) / dt
                t0 = p[KPP] * up0 + p[KPY] * up1 - p[SUB] * p[KNPP] * uffp
                t1 = p[KYP] * up0 + p[KYY] * up1 - p[SUB] * p[KNYP] * uffp
                q0, q1 = p[WFP] * (t0 - in0 * a0), p[WFY] * (t1 - in1 * a1)
                u0 = upid0 + uff + p[KI00] * q0 + p[KI01] * q1
                u1 = upid1 + p[KI10] * q0 + p[KI11] * q1
                u0 = -p[UP] if u0 < -p[UP] else (p[UP] if u0 > p[UP] else u0)
                u1 = -p[UY] if u1 < -p[UY] else (p[UY] if u1 > p[UY] else u1)
                if p[LEARN] != 0.0:
                    still = act0 and abs(e0) >= p[STOPE] and t < p[STOPT]
                    if still:
                        in0 += p[PHIP] * e0 + p[PSIP] * (e0 - ep0) / dt
                    in0 = p[LOP] if in0 < p[LOP] else (p[HIP] if in0 > p[HIP] else in0)
                    act0 = still
                    still = act1 and abs(e1) >= p[STOPE] and t < p[STOPT]
                    if still:
                        in1 += p[PHIY] * e1 + p[PSIY] * (e1 - ep1) / dt
                    in1 = p[LOY] if in1 < p[LOY] else (p[HIY] if in1 > p[HIY] else in1)
                    act1 = still
                if p[RANDOM] != 0.0 and k % nhold == 0:
                    rng = (16807 * rng) % 2147483647
                    v = p[RLO] + (p[RHI] - p[RLO]) * float(rng - 1) / 2147483645.0
                d0, d1 = p[GP] * v, p[GY] * v
                k10, k11, k12, k13 = rhs(p, x0, x1, x2, x3, u0, u1, d0, d1)
                k20, k21, k22, k23 = rhs(p, x0 + 0.5 * dt * k10, x1 + 0.5 * dt * k11,
                                         x2 + 0.5 * dt * k12, x3 + 0.5 * dt * k13, u0, u1, d0, d1)
                k30, k31, k32, k33 = rhs(p, x0 + 0.5 * dt * k20, x1 + 0.5 * dt * k21,
                                         x2 + 0.5 * dt * k22, x3 + 0.5 * dt * k23, u0, u1, d0, d1)
                k40, k41, k42, k43 = rhs(p, x0 + dt * k30, x1 + dt * k31, x2 + dt * k32,
                                         x3 + dt * k33, u0, u1, d0, d1)
                wp0, wp1 = x2, x3
                x0 += dt / 6.0 * (k10 + 2.0 * k20 + 2.0 * k30 + k40)
                x1 += dt / 6.0 * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
                x2 += dt / 6.0 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
                x3 += dt / 6.0 * (k13 + 2.0 * k23 + 2.0 * k33 + k43)
                ep0, ep1, up0, up1, uffp = e0, e1, u0, u1, uff
            X[sc, 0], X[sc, 1], X[sc, 2], X[sc, 3] = x0, x1, x2, x3

    return run


@functools.lru_cache(maxsize=4)
def _jax_kernel(p: tuple, index: tuple):
    import jax
    from jax import lax

    jnp = _jax_numpy()

    q = {k: p[i] for k, i in index if i < len(p)}
    dt, n, nhold = q["DT"], int(q["N"]), int(q["NHOLD"])
    ml2 = q["M"] * q["L"] * q["L"]
    lo, hi = jnp.array([q["LOP"], q["LOY"]]), jnp.array([q["HIP"], q["HIY"]])
    phi, psi = jnp.array([q["PHIP"], q["PHIY"]]), jnp.array([q["PSIP"], q["PSIY"]])
    kp, ki, kd = (jnp.array([q[a], q[b]]) for a, b in (("KPP_", "KPY_"), ("KIP", "KIY"),
                                                          ("KDP", "KDY")))
    r, umax = jnp.array([q["RP"], q["RY"]]), jnp.array([q["UP"], q["UY"]])

    def rhs(x, u, d):
        s, c = jnp.sin(x[0]), jnp.cos(x[0])
        k2 = (q["KPP"] * u[0] + q["KPY"] * u[1] + d[0] - q["DP"] * x[2] - ml2 * x[3] * x[3] * s * c
              - q["M"] * q["G"] * q["L"] * c) / q["JP"]
        k3 = ((q["KYP"] * u[0] + q["KYY"] * u[1] + d[1] - q["DY"] * x[3]
               + 2.0 * ml2 * s * c * x[2] * x[3]) / (q["JY"] + ml2 * c * c))
        return jnp.stack([x[2], x[3], k2, k3])

    def step(carry, k):
        x, IN, integ, ep, wp, up, uffp, act, rng, v = carry
        t, e = k * dt, r - x[:2]
        integ = integ + e * dt
        upid = kp * e + ki * integ + kd * (e - ep) / dt
        uff = q["KFF"] * jnp.cos(x[0])
        a = (x[2:] - wp) / dt
        tau = jnp.stack([q["KPP"] * up[0] + q["KPY"] * up[1] - q["SUB"] * q["KNPP"] * uffp,
                         q["KYP"] * up[0] + q["KYY"] * up[1] - q["SUB"] * q["KNYP"] * uffp])
        qq = jnp.array([q["WFP"], q["WFY"]]) * (tau - IN * a)
        u = jnp.stack([upid[0] + uff + q["KI00"] * qq[0] + q["KI01"] * qq[1],
                       upid[1] + q["KI10"] * qq[0] + q["KI11"] * qq[1]])
        u = jnp.where(u < -umax, -umax, jnp.where(u > umax, umax, u))
        if q["LEARN"] != 0.0:
            still = act & (jnp.abs(e) >= q["STOPE"]) & (t < q["STOPT"])
            IN = jnp.where(still, IN + phi * e + psi * (e - ep) / dt, IN)
            IN = jnp.where(IN < lo, lo, jnp.where(IN > hi, hi, IN))
            act = still
        if q["RANDOM"] != 0.0:
            new = k % nhold == 0
            rng = jnp.where(new, (16807 * rng) % 2147483647, rng)
            v = jnp.where(new, q["RLO"] + (q["RHI"] - q["RLO"]) * (rng - 1).astype(jnp.float64)
                          / 2147483645.0, v)
        d = jnp.stack([q["GP"] * v, q["GY"] * v])
        k1 = rhs(x, u, d)
        k2 = rhs(x + 0.5 * dt * k1, u, d)
        k3 = rhs(x + 0.5 * dt * k2, u, d)
        k4 = rhs(x + dt * k3, u, d)
        wp = x[2:]
        x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return (x, IN, integ, e, wp, u, uff, act, rng, v), None

    def one(seed):
        x0 = jnp.array([q["TH0"], q["PS0"], 0.0, 0.0])
        init = (x0, jnp.array([q["IN0P"], q["IN0Y"]]), jnp.zeros(2), r - x0[:2], jnp.zeros(2),
                jnp.array([q["KI00"] * q["TRIM"], q["KI10"] * q["TRIM"]]),
                jnp.asarray(q["UFF0"]), jnp.array([True, True]), seed, jnp.asarray(0.0))
        final, _ = lax.scan(step, init, jnp.arange(n, dtype=jnp.int64))
        return final[0]

    return jax.jit(jax.vmap(one))
