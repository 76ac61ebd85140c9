"""Components declared in users' own files: a scheme, a disturbance and a metric, each in one new
file, reach every command; the shipped example controller; the public API; broken user files.

References: the new disturbance's signal typed in numpy, the new metric computed in numpy from the
logged trajectory, the compiled loop against the CasADi VM, python-control's own objects.
"""

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "custom_controller.py"

SCHEME_FILE = '''
import casadi as ca
import twinrotor as tr

class PDOnly(tr.Scheme):
    name = "test-pd"
    description = "PD on the error with gravity feed-forward"
    params = (*tr.axis_params("tpd.kp", (50.0, 60.0), "V/rad", "proportional gain"),
              *tr.axis_params("tpd.kd", (14.0, 22.0), "V s/rad", "rate gain"))
    state = tr.axis_states("e_last", "rad", "previous error")
    internals = (tr.Signal("u_ff", "V", "feed-forward"),)

    def init(self, ctx):
        ctx.set("e_last", ctx.e0)

    def step(self, ctx):
        de = (ctx.e - ctx.state("e_last")) / ctx.dt
        ctx.update("e_last", ctx.e)
        u_ff = ctx.nom.ff_gain * ca.cos(ctx.y[0])
        ctx.log("u_ff", u_ff)
        return ctx.param("tpd.kp") * ctx.e + ctx.param("tpd.kd") * de + ca.vertcat(u_ff, 0)

SCHEME = PDOnly()
'''

DISTURBANCE_FILE = '''
import casadi as ca
import twinrotor as tr

class Chirp(tr.Disturbance):
    name = "chirp"
    description = "a linear chirp a sin(2 pi (f0 t + k t^2 / 2))"
    params = (tr.Param("disturbance.chirp_amplitude", 4.0, "-", "chirp amplitude"),
              tr.Param("disturbance.chirp_rate", 0.2, "Hz/s", "frequency rate k", lo=0.0))

    def signal(self, ctx):
        t = ctx.t
        return ctx.param("disturbance.chirp_amplitude") * ca.sin(
            2 * ca.pi * (0.1 * t + 0.5 * ctx.param("disturbance.chirp_rate") * t * t))

COMPONENTS = [Chirp()]
'''

METRIC_FILE = '''
import math
import casadi as ca
import twinrotor as tr

class PeakVoltage(tr.Metric):
    name = "peak_voltage"
    description = "largest |u| over the run"
    outputs = (tr.Output("peak_voltage", "V", "largest applied |u|"),)
    state = (tr.State("u_peak", "V", "largest |u| so far"),)

    def update(self, a, s):
        return {"u_peak": ca.fmax(a["u_peak"], ca.fabs(s.u))}

    def finalize(self, a, run):
        return {"peak_voltage": float(a["u_peak"])}

COMPONENTS = [PeakVoltage()]
'''


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("plugins")
    for name, text in (("scheme.py", SCHEME_FILE), ("chirp.py", DISTURBANCE_FILE),
                       ("peak.py", METRIC_FILE)):
        (d / name).write_text(textwrap.dedent(text))
    return d


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "twinrotor", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


def _plugins(d):
    return ["--plugin", d / "chirp.py", "--plugin", d / "peak.py"]


def test_new_components_reach_simulate_and_list_params(plugin_dir, tmp_path):
    """One new file each: the scheme runs in simulate, the chirp drives the plant (its torque
    equals gain x the chirp typed in numpy, to the 10 digits of the CSV) and the peak-voltage metric appears in the
    record and equals max |u| of the logged run (exact); --list-params lists their keys."""
    csv = tmp_path / "run.csv"
    proc = _cli("simulate", *_plugins(plugin_dir), "--controller", plugin_dir / "scheme.py",
                "--disturbance", "chirp", "--duration", "3", "--json", "--out", csv)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["controller"] == "test-pd"
    m = out["metrics"]
    assert out["units"]["pitch_peak_voltage"] == "V"
    df = pd.read_csv(csv, comment="#")  # after the provenance's comment lines
    t = df["t [s]"].to_numpy()
    chirp = 4.0 * np.sin(2 * np.pi * (0.1 * t + 0.5 * 0.2 * t**2))
    np.testing.assert_allclose(df["d_theta [N m]"], 0.076 * chirp, rtol=1e-9, atol=1e-15)  # CSV: 10 digits
    assert m["pitch_peak_voltage"] == pytest.approx(np.max(np.abs(df["u_theta [V]"])), rel=1e-9)
    assert m["yaw_peak_voltage"] == pytest.approx(np.max(np.abs(df["u_psi [V]"])), rel=1e-9)
    assert "u_ff [V]" in df.columns
    proc = _cli("simulate", *_plugins(plugin_dir), "--plugin", plugin_dir / "scheme.py",
                "--list-params")
    assert proc.returncode == 0, proc.stderr
    keys = {line.split()[0] for line in proc.stdout.splitlines()}
    assert {"tpd.kp_pitch", "tpd.kd_yaw", "disturbance.chirp_amplitude",
            "disturbance.chirp_rate"} <= keys


def test_new_components_reach_sweep_columns_and_margins(plugin_dir, tmp_path):
    """The compiled sweep runs the new scheme beside pid under the new and a built-in disturbance
    and has the new metric's columns; margins linearises the new scheme (exit 0, stable)."""
    out = tmp_path / "sw"
    proc = _cli("sweep", *_plugins(plugin_dir), "--controller", f"{plugin_dir / 'scheme.py'},pid",
                "--disturbance", "chirp,sine", "--duration", "2", "--out", out, "--format", "csv",
                "--no-progress")
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(out / "results.csv", comment="#")
    assert len(df) == 4 and {"pitch_peak_voltage", "yaw_peak_voltage"} <= set(df.columns)
    assert set(df["disturbance.kind"]) == {"chirp", "sine"}
    assert (df["pitch_peak_voltage"] > 0).all()
    proc = _cli("margins", "--controller", plugin_dir / "scheme.py", "--json", "--quick")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert r["closed_loop"]["stable"] and r["run"]["controller"] == "test-pd"
    assert r["pitch"]["phase_margin_deg"] > 0


def test_new_components_in_process_compiled_equals_vm(plugin_dir):
    """Registered in process, the new scheme's compiled loop equals its VM loop to 1e-12 under
    the new disturbance, and the new metric is a column of run_sweep's table."""
    import twinrotor as tr
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen.loop import compiled_loop

    from twinrotor.components import unregister

    added = [*tr.load_plugin(plugin_dir / "chirp.py")["COMPONENTS"],
             *tr.load_plugin(plugin_dir / "peak.py")["COMPONENTS"]]
    scheme = tr.load_scheme(plugin_dir / "scheme.py")
    try:
        cfg = tr.Config().with_overrides({"disturbance.kind": "chirp", "sim.duration": 2.0})
        loop = closed_loop(scheme, cfg)
        P = loop.vector(cfg)
        z_c = compiled_loop(loop).run(P[None, :], 1)[0]
        z_vm, _ = loop.run(P)
        np.testing.assert_allclose(z_c, z_vm, rtol=1e-12, atol=1e-12)
        sw = tr.Sweep(axes=(("controller", (str(plugin_dir / "scheme.py"),)),),
                      base={"disturbance.kind": "chirp", "sim.duration": 1.0})
        assert {str(plugin_dir / "chirp.py"), str(plugin_dir / "peak.py")} <= set(sw.plugins)
        df = tr.run_sweep(sw, progress=False)
        assert df["pitch_peak_voltage"].iloc[0] == pytest.approx(
            tr.simulate(scheme, cfg.with_overrides({"sim.duration": 1.0})).metrics["pitch_peak_voltage"],
            rel=1e-12)
    finally:
        for c in added + [scheme]:
            unregister(c)
    assert "peak_voltage" not in tr.METRICS and "chirp" not in tr.DISTURBANCES


# ------------------------------------------------------------------------------------------------
def test_example_controller_in_every_command(tmp_path):
    """examples/custom_controller.py: simulate under the pulse (exit 0, settles within 30 s),
    margins (exit 0, stable), a compiled sweep beside pid-afc (exit 0, 2 rows)."""
    proc = _cli("simulate", "--controller", EXAMPLE, "--disturbance", "pulse", "--json")
    assert proc.returncode == 0, proc.stderr
    m = json.loads(proc.stdout)["metrics"]
    assert m["pitch_settled"] and m["yaw_settled"] and not m["diverged"]
    proc = _cli("margins", "--controller", EXAMPLE, "--json", "--quick")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["closed_loop"]["stable"]
    out = tmp_path / "ex"
    proc = _cli("sweep", "--controller", f"{EXAMPLE},pid-afc", "--disturbance", "sine",
                "--duration", "2", "--out", out, "--format", "csv", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(out / "results.csv", comment="#")
    assert len(df) == 2


def test_example_controller_compiled_equals_vm():
    """The example's generated C equals the CasADi VM to 1e-12 under each disturbance."""
    import twinrotor as tr
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen.loop import compiled_loop

    scheme = tr.load_scheme(EXAMPLE)
    for kind in ("sine", "pulse", "random"):
        cfg = tr.Config().with_overrides({"disturbance.kind": kind, "sim.duration": 3.0})
        loop = closed_loop(scheme, cfg)
        P = loop.vector(cfg)
        np.testing.assert_allclose(compiled_loop(loop).run(P[None, :], 1)[0], loop.run(P)[0],
                                   rtol=1e-12, atol=1e-12)


def test_example_controller_equals_hand_written_loop():
    """The example scheme inside the loop equals its equations typed here with numpy (PD on the
    rates, feed-forward, forward-sum integral; saturation; RK4 of eqs 7-8) to 1e-10 over 1 s."""
    import twinrotor as tr
    from twinrotor.model import Plant

    r = tr.simulate(EXAMPLE, {"sim.duration": 1.0, "disturbance.kind": "none"})
    P = Plant()
    ml2, mgl = P.m_h * P.l_cm**2, P.m_h * P.g * P.l_cm

    def f(x, u):
        s, c = math.sin(x[0]), math.cos(x[0])
        thdd = (P.K_pp * u[0] + P.K_py * u[1] - P.D_p * x[2] - ml2 * x[3]**2 * s * c - mgl * c) / (P.J_p + ml2)
        psdd = (P.K_yp * u[0] + P.K_yy * u[1] - P.D_y * x[3] + 2 * ml2 * s * c * x[2] * x[3]) / (P.J_y + ml2 * c * c)
        return np.array([x[2], x[3], thdd, psdd])

    kp, ki, kd = np.array([40.0, 50.0]), np.array([20.0, 25.0]), np.array([12.0, 20.0])
    ref = np.radians([20.0, 20.0])
    x, ie, dt = np.zeros(4), np.zeros(2), 1e-3
    for k in range(1000):
        np.testing.assert_allclose(x, r.states[:, k], rtol=0, atol=1e-10)
        e = ref - x[:2]
        ie = ie + e * dt
        u = kp * e - kd * x[2:] + ki * ie + np.array([mgl / P.K_pp * math.cos(x[0]), 0.0])
        u = np.clip(u, [-24, -15], [24, 15])
        k1 = f(x, u)
        k2 = f(x + dt / 2 * k1, u)
        k3 = f(x + dt / 2 * k2, u)
        k4 = f(x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.mark.parametrize("text, needle", [
    ("import casadi as ca\nSCHEME = (\n", "line"),
    ("raise RuntimeError('boom')\n", "RuntimeError: boom"),
    ("X = 1\n", "defines neither SCHEME"),
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 's'\nSCHEME = S\n", "not the class"),
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'bad-shape'\n"
     "    def step(self, ctx):\n        return ctx.e[0]\nSCHEME = S()\n", "2 voltages"),
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'bad-state'\n"
     "    state = tr.axis_states('q', '-', 'x')\n"
     "    def step(self, ctx):\n        return ctx.e\nSCHEME = S()\n", "does not update state q_theta"),
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'bad-param'\n"
     "    def step(self, ctx):\n        return ctx.param('nope.k') * ctx.e\nSCHEME = S()\n",
     "nope.k"),
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'bad-code'\n"
     "    def step(self, ctx):\n        return undefined_name\nSCHEME = S()\n", "NameError"),
    ("import sys\nsys.exit(0)\n", "line 2: exits when it is loaded (SystemExit 0)"),
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'exits'\n"
     "    def step(self, ctx):\n        raise SystemExit(3)\nSCHEME = S()\n",
     "line 5: step of scheme 'exits' exits (SystemExit 3)"),
])
def test_broken_user_file_one_line_exit_2(tmp_path, text, needle):
    """A broken scheme file (syntax error, exception, no SCHEME, a class instead of an instance,
    wrong output shape, a state not updated, an undeclared parameter, a failing step): exit 2,
    one line naming the file and the problem, no traceback."""
    path = tmp_path / "bad.py"
    path.write_text(text)
    proc = _cli("simulate", "--controller", path, "--duration", "1")
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and needle in proc.stderr
    assert str(path) in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_relative_scheme_path_names_the_line_of_the_fault(tmp_path):
    """A scheme file given by a path relative to the working directory is reported at the line
    of its fault (the `if` on a symbol, line 6), as the same file given by its absolute path."""
    (tmp_path / "branch.py").write_text(
        "import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'branchy'\n"
        "    def step(self, ctx):\n        x = ctx.e\n        if x[0] > 0:\n"
        "            return x\n        return -x\nSCHEME = S()\n")
    for given in ("branch.py", str(tmp_path / "branch.py")):
        proc = subprocess.run([sys.executable, "-m", "twinrotor", "simulate", "--controller",
                               given, "--duration", "1"], capture_output=True, text=True,
                              cwd=tmp_path, timeout=120)
        assert proc.returncode == 2 and "line 6: step of scheme 'branchy' branches" in \
            proc.stderr, (given, proc.stderr)


# ------------------------------------------------------------------------------------------------
def test_public_api_in_python_control_shape():
    """`import twinrotor as tr; r = tr.simulate('pid-afc', {...})`: states/inputs/outputs with
    labels; to_pandas has a column per signal indexed by time; to_response is a
    control.TimeResponseData whose labelled arrays equal the result's; metrics are one flat
    record with the sweep's columns."""
    import control as ct

    import twinrotor as tr
    from twinrotor.metrics import metric_columns

    r = tr.simulate("pid-afc", {"disturbance.kind": "sine", "sim.duration": 2.0})
    df = r.to_pandas()
    assert list(df.columns) == list(r.names) and df.index.name == "t" and len(df) == 2000
    resp = r.to_response()
    assert isinstance(resp, ct.TimeResponseData)
    assert resp.state_labels == ["theta", "psi", "theta_dot", "psi_dot"]
    assert resp.input_labels == ["u_theta", "u_psi", "d_theta", "d_psi"]
    assert resp.output_labels == ["theta", "psi"]
    np.testing.assert_array_equal(resp.states, r.states)
    np.testing.assert_array_equal(resp.outputs, df[["theta", "psi"]].to_numpy().T)
    assert list(r.metrics) == list(metric_columns())
    assert r.metrics["pitch_settling_time"] == pytest.approx(
        tr.simulate("pid-afc", tr.Config().with_overrides(["disturbance.kind=sine",
                                                           "sim.duration=2"])
                    ).metrics["pitch_settling_time"], rel=0)


def test_api_one_liner_from_a_fresh_process():
    """The README's one-liner runs in a fresh interpreter."""
    code = ("import twinrotor as tr; r = tr.simulate('pid-afc', {'disturbance.kind': 'sine'}); "
            "r.to_pandas(); r.to_response(); print(r.metrics['pitch_settled'])")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "True"


def test_config_takes_typed_mappings_and_text_alike():
    """Config.with_overrides: a mapping of typed values and KEY=VALUE text give the same
    configuration; a bad key or value names it."""
    import twinrotor as tr

    a = tr.Config().with_overrides({"pid.kp_pitch": 60.0, "pid.derivative": "measurement",
                                    "disturbance.seed": 3, "perturb.m_h": 0.1})
    b = tr.Config().with_overrides(["pid.kp_pitch=60", "pid.derivative=measurement",
                                    "disturbance.seed=3", "perturb.m_h=0.1"])
    assert a == b and a.pid.kp_pitch == 60.0 and a["disturbance.seed"] == 3
    with pytest.raises(tr.TwinrotorInputError, match="pid.kp_pitch"):
        tr.Config().with_overrides({"pid.kp_pitch": "fast"})
    with pytest.raises(tr.TwinrotorInputError, match="valid pid keys"):
        tr.Config().with_overrides({"pid.kp": 1.0})


def test_layout_blocks_and_lookup():
    """Layout: entries by name, contiguous blocks by prefix, a non-contiguous block refused."""
    from twinrotor.layout import Layout

    L = Layout.concat([("x.", ("a", "b")), ("c.", ("p", "q", "r"))])
    v = np.arange(5.0)
    assert L.get(v, "c.q") == 3.0 and list(L.sub(v, ["c.r", "x.a"])) == [4.0, 0.0]
    assert L.slice("c.") == slice(2, 5) and list(L.part(v, "x.")) == [0.0, 1.0]
    with pytest.raises(ValueError, match="repeat"):
        Layout(["a", "a"])
    with pytest.raises(ValueError, match="contiguous"):
        Layout(["x.a", "y.b", "x.c"]).slice("x.")


# ------------------------------------------------------------------------------------------------
# review findings: a user's scheme file behaves like a built-in everywhere
def test_scheme_file_parameters_settable_without_plugin(tmp_path):
    """`--controller FILE.py` alone makes the file's parameters known to --set, --axis and
    --list-params; the sweep table names the scheme, and its declaration stores the file's
    absolute path (a worker in another directory finds it)."""
    proc = _cli("simulate", "--controller", EXAMPLE, "--set", "pdi.kp_pitch=30", "--duration", "2",
                "--json")
    assert proc.returncode == 0, proc.stderr
    proc = _cli("simulate", "--controller", EXAMPLE, "--list-params")
    assert "pdi.kp_pitch" in proc.stdout
    out = tmp_path / "sw"
    proc = _cli("sweep", "--controller", "examples/custom_controller.py", "--axis",
                "pdi.kp_pitch=30,40", "--duration", "1", "--out", out, "--format", "csv",
                "--no-progress", cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(out / "results.csv", comment="#")
    assert set(df["controller"]) == {"pd-ff-i"} and len(df) == 2
    spec = json.loads((out / "sweep.json").read_text())["sweep"]
    assert spec["axes"][0][1] == [str(EXAMPLE.resolve())]
    from twinrotor.engines.sweep import run_chunk

    here = os.getcwd()
    try:
        os.chdir("/")
        again = run_chunk(spec, 0, threads=1)
    finally:
        os.chdir(here)
    np.testing.assert_allclose(again["pitch_iae"], df["pitch_iae"], rtol=1e-12)


def test_changed_scheme_file_replaces_the_old_one(tmp_path):
    """Loading a file again after its parameter defaults changed registers the new version (no
    'declared twice' error) and simulate uses the new default."""
    import twinrotor as tr

    path = tmp_path / "p.py"
    body = ("import twinrotor as tr\nclass P(tr.Scheme):\n    name = 'reload-p'\n"
            "    params = tr.axis_params('rp.kp', ({k}, 60.0), 'V/rad', 'gain')\n"
            "    def step(self, ctx):\n        return ctx.param('rp.kp') * ctx.e\nSCHEME = P()\n")
    path.write_text(body.format(k=50.0))
    a = tr.simulate(str(path), {"sim.duration": 0.5}, log=False)
    path.write_text(body.format(k=20.0))
    b = tr.simulate(str(path), {"sim.duration": 0.5}, log=False)
    assert tr.Config()["rp.kp_pitch"] == 20.0
    assert a.metrics["pitch_iae"] != b.metrics["pitch_iae"]


@pytest.mark.parametrize("text, needle", [
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'pid'\n"
     "    def step(self, ctx):\n        return ctx.e\nSCHEME = S()\n", "already registered"),
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'my pid'\n"
     "    def step(self, ctx):\n        return ctx.e\nSCHEME = S()\n", "no spaces or commas"),
    ("import twinrotor as tr\nclass S(tr.Scheme):\n    name = 'clash'\n"
     "    internals = (tr.Signal('theta', 'V', 'x'),)\n"
     "    def step(self, ctx):\n        ctx.log('theta', ctx.e[0])\n        return ctx.e\nSCHEME = S()\n",
     "name of a signal every loop logs"),
])
def test_scheme_name_and_signal_clashes_refused(tmp_path, text, needle):
    """A scheme file whose name clashes with a built-in, is not a valid name, or logs an internal
    with a core signal's name: exit 2, one line naming the file."""
    path = tmp_path / "clash.py"
    path.write_text(text)
    proc = _cli("simulate", "--controller", path, "--duration", "1")
    assert proc.returncode == 2 and needle in proc.stderr and str(path) in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("text, needle", [
    ("import casadi as ca\nimport twinrotor as tr\nclass M(tr.Metric):\n    name = 'badm'\n"
     "    outputs = (tr.Output('bad_out', '-', 'x'),)\n"
     "    state = (tr.State('a', '-', 'x'), tr.State('b', '-', 'x'))\n"
     "    def update(self, a, s):\n        return {'a': a['a']}\n"
     "    def finalize(self, a, run):\n        return {'bad_out': a['a']}\nCOMPONENTS = [M()]\n",
     "update must return"),
    ("import twinrotor as tr\nclass M(tr.Metric):\n    name = 'iae2'\n"
     "    outputs = (tr.Output('iae', 'deg s', 'x'),)\n"
     "    state = (tr.State('a', '-', 'x'),)\n"
     "    def update(self, a, s):\n        return {'a': a['a']}\n"
     "    def finalize(self, a, run):\n        return {'iae': 0.0}\nCOMPONENTS = [M()]\n",
     "already reported by metric"),
    ("import twinrotor as tr\nclass D(tr.Disturbance):\n    name = 'badd'\n"
     "    def signal(self, ctx):\n        ctx.update('nope', 1.0)\n        return 0.0\nCOMPONENTS = [D()]\n",
     "does not declare"),
])
def test_broken_plugin_disturbance_or_metric_one_line(tmp_path, text, needle):
    """A plugin metric that returns the wrong accumulators or reuses a built-in output name, a
    disturbance that updates an undeclared state: exit 2, one line naming the file, no traceback."""
    path = tmp_path / "bad_plugin.py"
    path.write_text(text)
    proc = _cli("simulate", "--plugin", path, "--duration", "1")
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr and str(path) in proc.stderr and "Traceback" not in proc.stderr


def test_metric_with_infinite_accumulator_is_not_divergence(tmp_path):
    """A plugin metric whose accumulator starts (and stays) at +inf does not make every run
    'diverged': divergence is the divergence metric's verdict alone."""
    path = tmp_path / "first.py"
    path.write_text("import math\nimport casadi as ca\nimport twinrotor as tr\n"
                    "class First(tr.Metric):\n    name = 'first_big_u'\n"
                    "    outputs = (tr.Output('t_big_u', 's', 'first time |u| > 100 V'),)\n"
                    "    state = (tr.State('t', 's', 'x', init=math.inf),)\n"
                    "    def update(self, a, s):\n"
                    "        return {'t': ca.if_else(ca.fabs(s.u) > 100, ca.fmin(a['t'], s.t), a['t'])}\n"
                    "    def finalize(self, a, run):\n        return {'t_big_u': a['t']}\n"
                    "COMPONENTS = [First()]\n")
    proc = _cli("simulate", "--plugin", path, "--duration", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    m = json.loads(proc.stdout)["metrics"]
    assert m["diverged"] is False and m["pitch_settling_time"] is not None
