"""hill-rig import: the digitized set -> curves, users' recordings -> trials.

Fixtures in a foreign layout are generated here from simulated trials of the core with
a perturbed parameter set (the truth is known): time in ms, position in mm with the
opposite sign, force in mN, a 50 Hz TTL stimulation pulse train, sampled at 500 Hz.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hill_rig_ros.io import read_dataset
from hill_rig_ros.io.curve import CURVE_FORMAT, read_curve, read_items, write_curve
from hill_rig_ros.io.importer import (ImportFailure, import_dataset, parse_map, read_sidecar,
                                      recording_to_trial)

DIGITIZED = Path(__file__).parent / "data" / "guenther2007_measured_digitized"
MAP = ["time=t_ms:ms", "position=pos_mm:mm:-1", "force=F_mN:mN", "stim=ttl:ttl"]


# ---------------------------------------------------------------------------------
# the digitized set

@pytest.fixture(scope="module")
def digitized(tmp_path_factory):
    out = tmp_path_factory.mktemp("dig") / "measured"
    rep = import_dataset([DIGITIZED], out, source_format="guenther2007-digitized")
    return out, rep


def test_digitized_set_becomes_21_curves_with_the_papers_conditions(digitized):
    out, rep = digitized
    trials, curves = read_items(out)
    assert trials == [] and len(curves) == 21          # 7 concentric, 8 isometric, 6 quick release
    by = {c.name: c for c in curves}
    assert sum(c.observable == "velocity_time" for c in curves) == 7
    assert sum(c.observable == "force_time" for c in curves) == 8
    assert sum(c.observable == "force_velocity" for c in curves) == 6
    c = by["c0100g_concentric"]
    assert c.load_kg == 0.1 and c.time_alignment == "lift_off"
    assert c.mtc_length_m == pytest.approx(0.0597, abs=1e-4)      # Sect. 3.1.2: 0.97 l_m,0 = 0.0597 m
    i = by["i100_isometric"]
    assert i.stimulation["on_s"] == 0.1 and i.stimulation["duration_s"] == pytest.approx(1.0)   # Fig. 7
    assert i.mtc_length_m == pytest.approx(0.0615)
    q = by["q1000g_quick_release"]
    assert q.release_time_s == 1.0 and q.time_alignment is None and q.time_s is None
    for cv in curves:
        assert cv.error_model == {"kind": "estimate"}
        assert cv.meta["assumptions"] and "Fig." in cv.meta["provenance"]["figure"]
    # the README's numbers, read back through the format (independent: measured on the files)
    k = int(np.argmax(c.shortening_velocity_m_per_s))
    assert c.shortening_velocity_m_per_s[k] == pytest.approx(0.1095, abs=5e-4)
    assert c.time_s[k] == pytest.approx(0.031, abs=1e-3)
    assert q.force_N[0] == pytest.approx(25.2, abs=0.05)
    assert by["q0400g_quick_release"].force_N[0] == pytest.approx(27.8, abs=0.05)
    # a trial reader on the same directory sees no trials and does not warn about curves
    with __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("error")
        assert read_dataset(out) == []


def test_digitized_backward_time_steps_are_declared(digitized):
    out, _ = digitized
    c = read_curve(out / "c0200g_concentric")
    t = c.time_s
    back = -np.diff(t)[np.diff(t) <= 0].min()
    assert c.meta["max_backward_step_s"] == pytest.approx(back)
    assert any("step back" in a for a in c.meta["assumptions"])


def test_curve_reader_names_file_row_and_column(tmp_path, digitized):
    out, _ = digitized
    src = out / "i100_isometric"
    d = tmp_path / "bad"
    d.mkdir()
    meta = json.loads(src.with_suffix(".json").read_text())
    lines = src.with_suffix(".csv").read_text().splitlines()
    lines[5] = lines[5].split(",")[0] + ",abc"
    (d / "x.csv").write_text("\n".join(lines) + "\n")
    meta.pop("csv_sha256")
    (d / "x.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"x\.csv: line 6 \(row 4\), column 'force_N': not a number: 'abc'"):
        read_curve(d / "x")
    # time going backwards beyond the declared jitter
    lines = src.with_suffix(".csv").read_text().splitlines()
    t3 = float(lines[3].split(",")[0])
    lines[4] = f"{t3 - 0.01!r}," + lines[4].split(",")[1]
    (d / "x.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"line 5 \(row 3\), column 'time_s': not strictly increasing"):
        read_curve(d / "x")
    # metadata
    bad = dict(meta, observable="force_time", mode="concentric")
    (d / "x.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"x\.json: observable 'force_time' belongs to mode 'isometric'"):
        read_curve(d / "x")
    bad = dict(meta, error_model={"kind": "known_sd", "sd": {"velocity": 0.1}})
    (d / "x.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"'error_model.sd' names column 'velocity'"):
        read_curve(d / "x")
    del meta["provenance"]
    (d / "x.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"missing required key 'provenance'"):
        read_curve(d / "x")


def test_curve_write_read_is_exact(tmp_path):
    rng = np.random.default_rng(3)
    v = np.sort(rng.uniform(0, 0.3, 40))
    f = 27.0 - 80.0 * v + rng.normal(0, 1e-3, 40)
    meta = {"observable": "force_velocity", "mode": "quick_release", "load_kg": 0.4, "mtc_length_m": 0.0615,
            "time_alignment": None, "release_time_s": 1.0,
            "stimulation": {"on_s": 0.0, "duration_s": 1.5, "level": 1.0},
            "error_model": {"kind": "known_sd", "sd": {"force_N": 1e-3}}, "provenance": {"source": "test"}}
    write_curve(tmp_path, "q", {"shortening_velocity_m_per_s": v, "force_N": f}, meta)
    c = read_curve(tmp_path / "q.json")
    assert c.meta["format"] == CURVE_FORMAT
    assert np.array_equal(c.force_N, f) and np.array_equal(c.shortening_velocity_m_per_s, v)
    with pytest.raises(FileExistsError):
        write_curve(tmp_path, "q", {"shortening_velocity_m_per_s": v, "force_N": f}, meta)
    with pytest.raises(ValueError, match="needs exactly the columns"):
        write_curve(tmp_path, "r", {"time_s": v, "force_N": f}, meta)
    assert not (tmp_path / "r.json").exists()


# ---------------------------------------------------------------------------------
# users' recordings in a foreign layout

def _perturbed_config():
    from hill_rig_ros.model import load_config
    cfg = load_config()
    m = dataclasses.replace(cfg.muscle, F_max_N=31.2, A_rel0=0.108, B_rel0_per_s=1.07, tau_q_s=0.027,
                            dU_SEE_nll=0.19, D_SE=0.35)
    return dataclasses.replace(cfg, muscle=m)


def _foreign(result, readings, path: Path, *, rate_div: int = 2, ttl_hz: float = 50.0,
             width_s: float = 0.005) -> dict:
    """Write a simulated trial in a foreign layout: every rate_div-th sample (1 kHz / rate_div),
    time in ms, position in mm (+ when the MTC lengthens), force in mN, a TTL pulse train."""
    t = result.time_s[::rate_div]
    pos_mm = -(readings["encoder_counts"] * 5e-6 * 1e3)[::rate_div]
    force = readings["force_N"]
    f_mN = (force[::rate_div] * 1e3) if force is not None else np.full(t.size, np.nan)   # empty cells
    on = result.plan.stim_on_s
    off = on + result.plan.stim_duration_s
    ph = (t - on) * ttl_hz
    ttl = np.where((t >= on - 1e-9) & (t < off - 1e-9) & ((ph - np.floor(ph + 1e-9)) < width_s * ttl_hz - 1e-9),
                   5.0, 0.0)
    with open(path, "w") as fh:
        fh.write("# exported by another lab's DAQ\n")
        fh.write("t_ms\tpos_mm\tF_mN\tttl\n")
        for row in zip(t * 1e3, pos_mm, f_mN, ttl):
            fh.write("\t".join("" if np.isnan(x) else f"{x:.6f}" for x in row) + "\n")
    return {"t": t, "pos_m": -pos_mm * 1e-3}


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    from hill_rig_ros.instruments import instrument_readings
    from hill_rig_ros.model import Mode, TrialPlan, Variant, simulate_trial
    cfg = _perturbed_config()
    d = tmp_path_factory.mktemp("foreign")
    out = {}
    plans = {"conc": (Mode.CONCENTRIC, TrialPlan(0.05, 0.6, None, 0.5), 0.2, 0.0597),
             "iso": (Mode.ISOMETRIC, TrialPlan(0.1, 0.4, None, 0.7), None, 0.0615),
             "qr": (Mode.QUICK_RELEASE, TrialPlan(0.02, 0.8, 0.42, 0.7), 0.4, 0.0615)}
    for key, (mode, plan, load, length) in plans.items():
        res = simulate_trial(cfg, mode, plan, load_kg=load, length_m=length,
                             variant=Variant.SERIAL_DAMPING_FORCE_DEPENDENT)
        rd = instrument_readings(res, cfg.instruments, mode, 11)
        path = d / f"{key}.tsv"
        truth = _foreign(res, rd, path)
        out[key] = (path, res, rd, truth)
    return d, out


def _side(d: Path, key: str, **kw) -> None:
    (d / f"{key}.sidecar.yaml").write_text("".join(f"{k}: {v}\n" for k, v in kw.items()))


def _import_foreign(d: Path, fx: dict, out: Path):
    """The three foreign recordings with their sidecars, imported into ``out``."""
    _side(d, "conc", mode="concentric", load_kg=0.2, mtc_length_m=0.0597)
    _side(d, "iso", mode="isometric", mtc_length_m=0.0615, transducer_compliance_m_per_N=5e-7)
    _side(d, "qr", mode="quick_release", load_kg=0.4, mtc_length_m=0.0615, release_s=0.42)
    return import_dataset([fx[k][0] for k in ("conc", "iso", "qr")], out, source_format="columns", maps=MAP)


def test_foreign_recordings_import_and_round_trip(foreign, tmp_path):
    d, fx = foreign
    out = tmp_path / "ds"
    rep = _import_foreign(d, fx, out)
    trials = {t.name: t for t in read_dataset(out)}
    assert set(trials) == {"conc", "iso", "qr"}
    for key, (path, res, rd, truth) in fx.items():
        tr = trials[key]
        assert tr.mode == res.mode.value and tr.sample_rate_hz == 1000.0
        n = min(tr.n_samples, res.time_s.size)
        # stimulation from the 50 Hz pulse train: onset and offset on the rig's ticks
        on, off = res.plan.stim_on_s, res.plan.stim_on_s + res.plan.stim_duration_s
        assert tr.meta["stim_on_s"] == pytest.approx(on, abs=1e-9)
        assert tr.meta["stim_on_s"] + tr.meta["stim_duration_s"] == pytest.approx(min(off, (n - 1) / 1e3 + 1e-3), abs=1.1e-3)
        st = tr.meta["import"]["stimulation"]
        assert st["source"] == "ttl_pulse_train" and st["pulse_rate_hz"] == pytest.approx(50.0, rel=1e-6)
        assert np.array_equal(tr.stim[:n] > 0, res.stim[:n] > 0) or key == "iso"
        ie = tr.meta["import"]["interpolation_error"]
        if key == "iso":
            # force mN -> N. Against the noise-free truth the resampled force is off by at most the
            # stated interpolation error plus the transducer noise the dropped samples carried
            # (4.5 SD); the source samples themselves are reproduced (to the 6-digit export)
            sd = math.hypot(0.01, 0.0030517578125 / math.sqrt(12))
            bound = ie["force_N"]["max"]
            assert bound < 0.02 * np.ptp(res.f_mtc_N)                       # a bound that says something
            assert np.abs(tr.force_N[:n] - res.f_mtc_N[:n]).max() <= bound + 4.5 * sd
            assert np.abs(tr.force_N[:n:2] - rd["force_N"][:n:2]).max() <= 1e-6
        else:
            # position: sign and unit converted, + up as the format says; against the true height
            # within the stated interpolation error + one count (source and re-quantisation)
            assert tr.position_m[:n][np.argmax(np.abs(tr.position_m[:n]))] > 0
            assert tr.resolution_m == pytest.approx(5e-6, rel=1e-6)          # detected step of the mm column
            bound = ie["position_m"]["max"]
            assert bound < 0.02 * np.ptp(res.height_m)
            assert np.abs(tr.position_m[:n] - res.height_m[:n]).max() <= bound + 5e-6 + 1e-12
            assert np.array_equal(tr.encoder_counts[:n:2], rd["encoder_counts"][:n:2])
            assert tr.force_N is None                                        # empty column: no readings
    assert trials["qr"].release_time_s == pytest.approx(0.42)
    assert "interpolation_error" in rep.summary() or "error <=" in rep.summary()


def test_foreign_dataset_analyses_without_hand_editing(foreign, tmp_path):
    """The imported trials go through the lab's reader and its fit residuals."""
    from hill_rig_ros.lab.data import load_dataset
    d, fx = foreign
    out = tmp_path / "ds"
    _import_foreign(d, fx, out)
    lab = {t.name: t for t in load_dataset(out)}
    assert lab["conc"].stim_on_s == pytest.approx(0.05) and lab["qr"].release_s == pytest.approx(0.42)
    # the smoothed velocity of the imported concentric trial peaks where the truth does
    res = fx["conc"][1]
    v_true = -res.v_m_m_per_s
    k = int(np.argmax(v_true))
    assert lab["conc"].velocity_m_per_s.max() == pytest.approx(v_true[k], rel=0.03)


# ---------------------------------------------------------------------------------
# bad inputs: every one names the file, the row and the column

def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


def _good_rows(n=40, dt_ms=1.0):
    rows = []
    for k in range(n):
        t = k * dt_ms
        rows.append(f"{t},{-0.005 * k},{0.0},{5.0 if 5 <= k < 30 and k % 2 == 1 else 0.0}")
    return rows


HEAD = "t_ms,pos_mm,F_mN,ttl"
KW = dict(maps=[parse_map(m) for m in MAP], mode="concentric", load_kg=0.1, length_m=0.0597)


def test_good_small_recording_imports(tmp_path):
    p = _write(tmp_path / "r.csv", "\n".join([HEAD] + _good_rows()) + "\n")
    ti = recording_to_trial(p, **KW)
    assert ti.columns["encoder_counts"][-1] == 39      # 39 * 5 um, sign flipped
    assert ti.meta["stim_on_s"] == pytest.approx(0.005)


@pytest.mark.parametrize("case, pattern", [
    ("missing_column", r"r\.csv: time: column 't_ms' not found \(the header has: time, pos_mm, F_mN, ttl\)"),
    ("duplicate_time", r"r\.csv: line 12 \(row 10\), column 't_ms': duplicated time"),
    ("backwards_time", r"r\.csv: line 12 \(row 10\), column 't_ms': time goes backwards"),
    ("nan_run", r"r\.csv: line 9 \(row 7\), column 'pos_mm': a run of 3 missing values"),
    ("nan_single_position", r"r\.csv: line 9 \(row 7\), column 'pos_mm': a missing value"),
    ("nan_run_force", r"r\.csv: line 9 \(row 7\), column 'F_mN': a run of 2 missing values"),
    ("not_a_number", r"r\.csv: line 9 \(row 7\), column 'F_mN': not a number: 'x1'"),
    ("empty_file", r"r\.csv: empty file \(no header row\)"),
    ("header_only", r"r\.csv: no data rows after the header \(line 1\)"),
    ("field_count", r"r\.csv: line 6 \(row 4\) has 3 fields, expected 4"),
    ("gap", r"r\.csv: line 22 \(row 20\), column 't_ms': a gap of"),
    ("no_stim", r"r\.csv: column 'ttl': the TTL channel is constant"),
])
def test_bad_recordings_are_named(tmp_path, case, pattern):
    rows = _good_rows()
    head = HEAD
    if case == "missing_column":
        head = "time,pos_mm,F_mN,ttl"
    elif case == "duplicate_time":
        rows[10] = "9.0" + rows[10][rows[10].index(","):]
    elif case == "backwards_time":
        rows[10] = "8.5" + rows[10][rows[10].index(","):]
    elif case in ("nan_run", "nan_single_position"):
        for k in range(7, 10 if case == "nan_run" else 8):
            c = rows[k].split(",")
            c[1] = "nan" if k % 2 else ""
            rows[k] = ",".join(c)
    elif case == "nan_run_force":
        for k in (7, 8):
            c = rows[k].split(",")
            c[2] = ""
            rows[k] = ",".join(c)
    elif case == "not_a_number":
        c = rows[7].split(",")
        c[2] = "x1"
        rows[7] = ",".join(c)
    elif case == "empty_file":
        head, rows = "", []
    elif case == "header_only":
        rows = []
    elif case == "field_count":
        rows[4] = ",".join(rows[4].split(",")[:3])
    elif case == "gap":
        for k in range(20, 40):
            c = rows[k].split(",")
            c[0] = str(float(c[0]) + 50.0)
            rows[k] = ",".join(c)
    elif case == "no_stim":
        rows = [",".join(r.split(",")[:3] + ["0.0"]) for r in rows]
    p = _write(tmp_path / "r.csv", "\n".join([head] + rows) + ("\n" if rows or head else ""))
    with pytest.raises(ImportFailure, match=pattern):
        recording_to_trial(p, **KW)


def test_ttl_high_at_the_first_sample_starts_the_stimulation_there(tmp_path):
    rows = [f"{k}.0,{-0.005 * k},0.0,{5.0 if k < 30 and k % 4 in (0, 1) else 0.0}" for k in range(40)]
    p = _write(tmp_path / "r.csv", "\n".join([HEAD] + rows) + "\n")
    ti = recording_to_trial(p, **KW)
    st = ti.report["stimulation"]
    assert st["starts_high"] and st["pulse_rate_hz"] == pytest.approx(250.0)
    assert ti.meta["stim_on_s"] == 0.0 and ti.meta["stim_duration_s"] == pytest.approx(0.032)  # 28 ms + 1 period
    assert any("high at the first sample" in a for a in ti.meta["import"]["assumptions"])


def test_bad_maps_and_settings(tmp_path):
    with pytest.raises(ImportFailure, match=r"--map 'position=pos_mm:inch': unknown unit 'inch' for position "
                                            r"\(allowed: m, cm, mm, um\)"):
        parse_map("position=pos_mm:inch")
    with pytest.raises(ImportFailure, match=r"unknown name 'speed'"):
        parse_map("speed=v")
    with pytest.raises(ImportFailure, match=r"SCALE must be finite and non-zero"):
        parse_map("force=F:N:0")
    p = _write(tmp_path / "r.csv", "\n".join([HEAD] + _good_rows()) + "\n")
    with pytest.raises(ImportFailure, match=r"r\.csv: load unknown"):
        recording_to_trial(p, **dict(KW, load_kg=None))
    with pytest.raises(ImportFailure, match=r"r\.csv: quick_release needs the release instant"):
        recording_to_trial(p, **dict(KW, mode="quick_release"))
    with pytest.raises(ImportFailure, match=r"r\.csv: unknown mode 'eccentric'"):
        recording_to_trial(p, **dict(KW, mode="eccentric"))
    side = _write(tmp_path / "s.yaml", "mode: concentric\nload: 0.1\n")
    with pytest.raises(ImportFailure, match=r"s\.yaml: unknown key 'load'"):
        read_sidecar(side)
    side = _write(tmp_path / "s.json", '{"load_kg": "heavy"}')
    with pytest.raises(ImportFailure, match=r"s\.json: key 'load_kg' must be a number"):
        read_sidecar(side)


def test_a_failed_import_leaves_nothing(tmp_path):
    good = _write(tmp_path / "a.csv", "\n".join([HEAD] + _good_rows()) + "\n")
    rows = _good_rows()
    rows[10] = "9.0" + rows[10][rows[10].index(","):]
    bad = _write(tmp_path / "b.csv", "\n".join([HEAD] + rows) + "\n")
    out = tmp_path / "out"
    with pytest.raises(ImportFailure, match=r"b\.csv: line 12"):
        import_dataset([good, bad], out, source_format="columns", maps=MAP, mode="concentric", load_kg=0.1,
                       length_m=0.0597)
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    # an existing dataset is neither touched nor replaced without --overwrite
    import_dataset([good], out, source_format="columns", maps=MAP, mode="concentric", load_kg=0.1, length_m=0.0597)
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(FileExistsError):
        import_dataset([good], out, source_format="columns", maps=MAP, mode="concentric", load_kg=0.1,
                       length_m=0.0597)
    with pytest.raises(ImportFailure):
        import_dataset([good, bad], out, source_format="columns", maps=MAP, mode="concentric", load_kg=0.1,
                       length_m=0.0597, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == before


def test_command_line(tmp_path, capsys):
    from hill_rig_ros.cli import main
    out = tmp_path / "m"
    assert main(["import", str(DIGITIZED), "--out", str(out), "--from", "guenther2007-digitized"]) == 0
    assert len(read_items(out)[1]) == 21
    good = _write(tmp_path / "a.csv", "\n".join([HEAD] + _good_rows()) + "\n")
    args = ["import", str(good), "--out", str(tmp_path / "u"), "--from", "columns", "--mode", "concentric",
            "--load-kg", "0.1", "--length-m", "0.0597"]
    for m in MAP:
        args += ["--map", m]
    assert main(args) == 0
    assert read_dataset(tmp_path / "u")[0].encoder_counts[-1] == 39
    assert main(args[:-2] + ["--map", "position=pos_mm:furlong"]) == 2
    assert "unknown unit 'furlong'" in capsys.readouterr().err


def test_a_dataset_may_mix_trials_and_curves(digitized, tmp_path):
    """Curves and trials side by side: read_items returns both, the trial reader only the
    trials and no warning about the curves; a broken curve is an error naming its file."""
    import shutil
    import warnings
    out, _ = digitized
    mixed = tmp_path / "mixed"
    shutil.copytree(out, mixed)
    good = _write(tmp_path / "a.csv", "\n".join([HEAD] + _good_rows()) + "\n")
    import_dataset([good], tmp_path / "t", source_format="columns", maps=MAP, mode="concentric", load_kg=0.1,
                   length_m=0.0597)
    for f in (tmp_path / "t").glob("a.*"):
        shutil.copy(f, mixed / f.name)
    trials, curves = read_items(mixed)
    assert [t.name for t in trials] == ["a"] and len(curves) == 21
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [t.name for t in read_dataset(mixed)] == ["a"]
    (mixed / "i100_isometric.csv").write_text("time_s,force_N\n0.1,1.0\n0.2,x\n0.3,2.0\n")
    with pytest.raises(ValueError, match=r"i100_isometric"):
        read_items(mixed)
