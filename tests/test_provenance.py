"""Provenance: every result names the version, the configuration, its changed values, a digest
of the whole configuration and the seeds; a recorded configuration replays the run bit for bit.

The references are independent of :meth:`Config.provenance`: the changed set is recomputed by
iterating the declared parameter specs and the plant's fields; equal configurations are built
two different ways (typed values and KEY=VALUE text, a named configuration and its values)."""

import csv
import json
import math

import numpy as np
import pandas as pd
import pytest

import twinrotor
from twinrotor import cli
from twinrotor.cli import simulate as cli_simulate
from twinrotor.components import PARAMS
from twinrotor.errors import TwinrotorInputError
from twinrotor.model.plant import PARAM_NAMES, Plant
from twinrotor.paper import PAPER_CONFIG
from twinrotor.params import Config
from twinrotor.rig import RIGS
from twinrotor.engines.sweep import Sweep, run_sweep


def _differs(a, b):
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return False
    return a != b


def _changed_by_specs(cfg):
    """The keys whose value differs from the default, from the declared specs and Plant()."""
    base = Plant()
    out = {f"plant.{n}" for n in PARAM_NAMES if _differs(getattr(cfg.plant, n), getattr(base, n))}
    out |= {f"perturb.{n}" for n in PARAM_NAMES if cfg.perturb.get(n, 0.0) != 0.0}
    out |= {key for key, spec in PARAMS.params.items() if _differs(cfg.value(key), spec.default)}
    return out


def _candidates(key, value):
    """Values other than ``value`` for ``key``, nearest first (some are refused by the checks)."""
    if key.startswith(("plant.", "perturb.")):
        return [value * (1 + 1e-9) if value else 1e-9, value * 1.01 if value else 0.01]
    spec = PARAMS[key]
    choices = spec.valid_choices()
    if choices:
        return [c for c in choices if c != value]
    if isinstance(value, int) and not isinstance(value, bool):
        return [value + 1, value - 1]
    if isinstance(value, tuple):  # a schedule of (time, value) pairs
        return [((0.0, 0.1),), ((0.0, 0.1), (1.0, 0.2))]
    return [v for v in (value * (1 + 1e-9), value * (1 - 1e-9), value + 1e-9, value - 1e-9, 0.5,
                        1.0, 0.0) if v != value]


def _cli_json(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    out = capsys.readouterr().out
    return status, json.loads(out)


def test_digest_changes_when_any_single_parameter_changes():
    """Every parameter key, plant field and perturbation, changed alone by the smallest candidate
    the validation accepts (a relative 1e-9 where it can), gives a digest unlike the defaults'
    and unlike every other single change (exact: SHA-256 of the canonical values)."""
    base = Config()
    keys = [f"plant.{n}" for n in PARAM_NAMES] + [f"perturb.{n}" for n in PARAM_NAMES]
    keys += list(PARAMS.params)
    digests, refused = {base.digest(): "defaults"}, []
    for key in keys:
        value = base.value(key)
        for v in _candidates(key, value):
            try:
                cfg = base.with_overrides({key: v})
            except TwinrotorInputError:
                continue
            break
        else:
            refused.append(key)
            continue
        d = cfg.digest()
        assert d not in digests, (key, digests.get(d))
        digests[d] = key
    # the keys no single change can leave valid (sim.start = on-stop needs stops.model = on; a
    # jitter or a deadline miss needs sim.jitter_model = uniform; a Coulomb torque needs
    # friction.model = coulomb)
    assert refused == ["sim.start", "sim.jitter", "sim.jitter_miss", "friction.coulomb_pitch",
                       "friction.coulomb_yaw"], refused


def test_equal_configurations_built_two_ways_have_equal_digests():
    """Config.named("paper") and Config() with the paper's values typed as KEY=VALUE text have
    one digest (and different names); so have Config.rig() and Config() with the rig's values,
    and a plant field and a zero perturbation set explicitly or left out."""
    named = Config.named("paper")
    text = Config().with_overrides([f"{k}={v!r}" if not isinstance(v, str) else f"{k}={v}"
                                    for k, v in PAPER_CONFIG.items()])
    assert named.name == "paper" and text.name == "default"
    assert named.digest() == text.digest()
    assert Config.rig("quanser").digest() == Config().with_overrides(RIGS["quanser"]).digest()
    assert Config.rig("quanser").name == "rig:quanser"
    explicit = Config().with_overrides({"perturb.m_h": 0.0, "plant.m_h": Plant().m_h})
    assert explicit.digest() == Config().digest()
    assert named.digest() != Config().digest()


def test_changed_equals_the_keys_that_differ_from_the_defaults():
    """``changed`` is the set of keys whose value differs from Config()'s, recomputed by iterating
    the parameter specs and the plant's fields: the named configuration's own changes, the rig's
    and the overrides, without a value set to its default; with the typed values (exact)."""
    default_kp = PARAMS["pid.kp_pitch"].default
    cfg = (Config.named("paper").with_rig("quanser")
           .with_overrides({"sim.duration": 2.0, "pid.kp_pitch": default_kp, "plant.m_h": 1.5,
                            "perturb.J_p": 0.1}))
    assert cfg.name == "paper+rig:quanser"
    prov = cfg.provenance()
    assert set(prov["changed"]) == _changed_by_specs(cfg)
    assert "pid.kp_pitch" not in prov["changed"] and prov["changed"]["plant.m_h"] == 1.5
    assert all(prov["changed"][k] == cfg.value(k) for k in prov["changed"])
    # the timing generator's seed acts only in a jittered loop
    assert prov["seeds"] == {k: cfg.value(k) for k in PARAMS.params
                             if k.endswith("seed") and k != "sim.jitter_seed"}
    jit = cfg.with_overrides({"sim.jitter_model": "uniform", "sim.jitter_seed": 4})
    assert jit.provenance()["seeds"]["sim.jitter_seed"] == 4
    assert set(prov) == {"version", "config", "changed", "digest", "seeds"}
    assert prov["version"] == twinrotor.__version__


def test_simulate_json_carries_the_configuration_digest(capsys):
    """`simulate --config paper --json` reports a provenance whose digest equals that of the
    Config built in the library for the same settings, with the name and seeds."""
    status, out = _cli_json(capsys, "simulate", "--config", "paper", "--controller", "pid",
                            "--duration", "1", "--seed", "3", "--json")
    assert status == 0
    ref = Config.named("paper").with_overrides({"sim.duration": 1.0, "disturbance.seed": 3})
    p = out["provenance"]
    assert p["digest"] == ref.digest()
    assert p["config"] == "paper"
    assert p["seeds"] == {"disturbance.seed": 3, "sensor.seed": 0}
    assert set(p["changed"]) == _changed_by_specs(ref)


def test_recorded_configuration_replays_the_run_bit_for_bit(tmp_path, capsys):
    """A run's configuration saved (Config.save) and loaded back (Config.load) has the same
    digest; `simulate --config RECORDED.toml` gives metrics equal to the original run's (exact),
    and so does a configuration rebuilt from the JSON provenance's `changed` alone."""
    argv = ["--controller", "pid-afc", "--disturbance", "random", "--seed", "7", "--duration", "1",
            "--json"]
    status, first = _cli_json(capsys, "simulate", "--config", "paper", "--rig", "quanser", *argv)
    assert status == 0
    cfg = (Config.named("paper").with_rig("quanser")
           .with_overrides({"disturbance.kind": "random", "disturbance.seed": 7,
                            "sim.duration": 1.0}))
    assert first["provenance"]["digest"] == cfg.digest()
    recorded = tmp_path / "recorded.toml"
    cfg.save(recorded)
    loaded = Config.load(recorded)
    assert loaded.digest() == cfg.digest() and loaded.name == str(recorded)
    assert Config().with_overrides(first["provenance"]["changed"]).digest() == cfg.digest()
    status, again = _cli_json(capsys, "simulate", "--config", recorded, "--controller", "pid-afc",
                              "--json")
    assert status == 0
    assert again["provenance"]["digest"] == cfg.digest()
    assert again["metrics"] == first["metrics"]


def test_simulate_csv_header_records_provenance_and_still_reads(tmp_path, capsys):
    """`simulate --out` starts with '# ' lines naming the version, config and digest; the
    project's reader of such files (--disturbance-file) skips them and returns the injected
    columns, equal to a reading with the csv module that skips '#' lines (to the 10 digits
    written, exact after parsing), and the file runs as a disturbance again."""
    out = tmp_path / "run.csv"
    status = cli.main(["simulate", "--config", "paper", "--controller", "pid", "--disturbance",
                       "pulse", "--duration", "1", "--out", str(out), "--json"])
    capsys.readouterr()
    assert status == 0
    lines = out.read_text().splitlines()
    digest = Config.named("paper").with_overrides({"disturbance.kind": "pulse",
                                                   "sim.duration": 1.0}).digest()
    assert lines[0] == (f"# twinrotor {twinrotor.__version__}; config paper; digest {digest}; "
                        "controller pid")
    assert all(l.startswith("# ") for l in lines[:3]) and lines[3].startswith("t [s],")
    with open(out, newline="") as fh:
        rows = [r for r in csv.reader(fh) if not r[0].startswith("#")]
    names = [c.split(" [")[0] for c in rows[0]]
    ref = np.array([[float(r[names.index("s_theta")]), float(r[names.index("s_psi")])]
                    for r in rows[1:]])
    w = cli_simulate._load_disturbance_file(str(out), 1000)
    assert w.shape == (1000, 2) and np.array_equal(w, ref)
    assert cli.main(["simulate", "--controller", "pid", "--disturbance-file", str(out),
                     "--duration", "1", "--json"]) == 0
    capsys.readouterr()


def test_sweep_axis_runs_only_the_schemes_that_declare_it(tmp_path):
    """An axis of afc.inertia_scale (3 values) with pid and pid-afc, and a loop-wide axis of
    disturbance.gain (2 values): pid runs once per gain (2 rows, the AFC axis empty), pid-afc 3 x 2
    (6 rows); the warnings column lists an axis that did not settle exactly when its
    *_settled column is false; sweep.json and the Parquet metadata carry the base
    configuration's provenance (digest of the Config with the same values)."""
    import pyarrow.parquet as pq

    sweep = Sweep(axes=(("controller", ("pid", "pid-afc")),
                        ("afc.inertia_scale", (0.5, 1.0, 1.5)),
                        ("disturbance.gain", (0.05, 0.1))),
                  base=(("sim.duration", 1.0), ("disturbance.kind", "sine")), config="paper")
    assert sweep.n_scenarios == 8
    df = run_sweep(sweep, out=tmp_path / "o", progress=False)
    assert df["controller"].value_counts().to_dict() == {"pid": 2, "pid-afc": 6}
    pid = df[df["controller"] == "pid"]
    assert pid["afc.inertia_scale"].isna().all()
    assert sorted(pid["disturbance.gain"]) == [0.05, 0.1]
    afc = df[df["controller"] == "pid-afc"]
    assert len({(a, b) for a, b in zip(afc["afc.inertia_scale"], afc["disturbance.gain"])}) == 6
    for _, r in df.iterrows():
        for ax in ("pitch", "yaw"):
            assert (f"{ax} did not settle" in r["warnings"]) == (not r[f"{ax}_settled"])
    base = Config().with_overrides({"sim.duration": 1.0, "disturbance.kind": "sine"})
    decl = json.loads((tmp_path / "o" / "sweep.json").read_text())
    assert decl["provenance"]["digest"] == base.digest() and decl["provenance"]["config"] == "paper"
    meta = pq.read_schema(tmp_path / "o" / "results.parquet").metadata
    assert json.loads(meta[b"twinrotor.provenance"])["digest"] == base.digest()
    assert set(pd.read_parquet(tmp_path / "o" / "results.parquet")["scenario"]) == set(range(8))


def test_list_params_marks_exactly_the_changed_keys(capsys):
    """`--config paper --rig quanser --set ... --list-params` marks with '*' exactly the keys whose
    value differs from the defaults (recomputed from the specs), not a key set to its default."""
    default_kp = PARAMS["pid.kp_pitch"].default
    status = cli.main(["simulate", "--config", "paper", "--rig", "quanser", "--set",
                       "sim.duration=2", "--set", f"pid.kp_pitch={default_kp!r}", "--set",
                       "plant.m_h=1.5", "--list-params"])
    text = capsys.readouterr().out
    assert status == 0
    rows = [l.split() for l in text.splitlines() if not l.startswith("* = ")]
    marked = {r[0] for r in rows if r[1] == "*"}
    ref = (Config.named("paper").with_rig("quanser")
           .with_overrides({"sim.duration": 2.0, "plant.m_h": 1.5}))
    assert marked == _changed_by_specs(ref)
    assert "pid.kp_pitch" not in marked and "plant.m_h" in marked
    assert text.splitlines()[-1].startswith("* = changed from the defaults by the configuration "
                                            "paper+rig:quanser")


def test_run_figure_title_names_scheme_config_rig_and_seeds():
    """The title of simulate --plot's figure names the scheme (as registered, not upper-cased),
    the disturbance and the reference in words, the configuration, the rig and the seeds."""
    from twinrotor.engines.run import simulate
    from twinrotor.viz.plots import plot_run, plt

    cfg = Config.rig("quanser").with_overrides({"sim.duration": 0.1, "disturbance.seed": 4})
    fig = plot_run(simulate("pid", cfg, check=False))
    title = fig._suptitle.get_text()
    plt.close(fig)
    assert title.startswith("pid, no disturbance, step reference\n"), title
    for part in ("config rig:quanser", "rig quanser", "disturbance.seed 4", "sensor.seed 0",
                 cfg.digest()[:12]):
        assert part in title, (part, title)


def test_sweep_warning_summary_names_the_scenarios(tmp_path, capsys):
    """`sweep` with a saturating PID (kp 400): the warnings column says saturation exactly where
    a *_saturation_fraction column exceeds 5 %, and the printed summary counts those scenarios
    and names each by its axis values."""
    out = tmp_path / "o"
    status = cli.main(["sweep", "--controller", "pid", "--axis", "disturbance.gain=0.05,0.1",
                       "--set", "pid.kp_pitch=400", "--duration", "1", "--out", str(out),
                       "--format", "csv", "--no-progress"])
    err = capsys.readouterr().err
    assert status == 0
    df = pd.read_csv(out / "results.csv", comment="#")
    sat = (df[["pitch_saturation_fraction", "yaw_saturation_fraction"]] > 0.05).any(axis=1)
    assert sat.any()
    assert list(df["warnings"].fillna("").str.contains("saturation")) == list(sat)
    line = next(l for l in err.splitlines() if "show saturation" in l)
    assert line.startswith(f"twinrotor: warning: {int(sat.sum())} of {len(df)} scenarios")
    for g in df.loc[sat, "disturbance.gain"]:
        assert f"(controller=pid, disturbance.gain={g})" in line
