"""The bad-input corpus: for every verb, inputs a user can get wrong, each answered with one line
naming what is wrong, exit status 2, no traceback, and nothing half-written."""

from __future__ import annotations

import sys

import pytest
from mcap.reader import make_reader

from tools.cli import main
from tools.lockstep_runner import RunRequest, run_scenario


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "not_utf8.toml").write_bytes(b"\xff\xfe[geometry]\n")
    (d / "not_utf8.csv").write_bytes(b"x_m,z_left_m,z_right_m\n\xff\n")
    (d / "not_utf8.ini").write_bytes(b"[leg0]\ninterface = \xff\n")
    (d / "steep.csv").write_text("x_m,z_left_m,z_right_m\n0,0,0\n1,0,0\n1.01,2.0,0\n3,0,0\n")
    (d / "tall.csv").write_text("x_m,z_left_m,z_right_m\n0,0,0\n1,0,0\n3,0.5,0\n5,0,0\n")
    (d / "a_file").write_text("")
    good = d / "good.mcap"
    run_scenario(RunRequest("leg-step", duration_s=0.01, out=good))
    with good.open("rb") as fh:  # damaged mid-way: 1000 bytes zeroed where the last chunk starts
        at = make_reader(fh).get_summary().chunk_indexes[-1].chunk_start_offset
    data = good.read_bytes()
    (d / "corrupt.mcap").write_bytes(data[:at] + bytes(1000) + data[at + 1000:])
    return d


# (argv with {d} for the corpus folder, a fragment of the one-line error)
CORPUS = [
    ("run leg-step --duration inf", "--duration must be positive, finite"),
    ("run leg-step --duration 1e400", "--duration must be positive, finite"),
    ("run leg-step --duration nan", "--duration must be positive, finite"),
    ("run leg-step --duration -1", "--duration must be positive"),
    ("run leg-step --duration 1e-12", "shorter than one control period"),
    ("run leg-step --seed -1", "--seed must be a non-negative integer"),
    ("run leg-step --seed abc", "invalid int value"),
    ("run leg-step --set mpc.np", "expected KEY=VALUE"),
    ("run leg-step --set nosuch.key=1", "unknown key 'nosuch'"),
    ("run leg-step --set mpc.np=abc", "'mpc.np' must be an integer"),
    ("run leg-step --set plant.nosuch=1", "unknown key 'nosuch'"),
    ("run leg-step --set hal.bus.bitrate_bps=5", "'bus.bitrate_bps' must be >= 10000"),
    ("run leg-step --set scenario.axis=w", "'axis' must be one of"),
    ("run nosuch", "unknown scenario 'nosuch'"),
    ("run leg-step --controller xyz", "invalid choice: 'xyz'"),
    ("run speed-bumps --terrain /nonexistent.csv", "terrain file not found"),
    ("run speed-bumps --terrain {d}/not_utf8.csv", "cannot read"),
    ("run speed-bumps --terrain {d}/steep.csv", "steeper than the tyres can climb"),
    ("run speed-bumps --terrain {d}/tall.csv", "more than a strut's stroke"),
    ("run speed-bumps --speed -1", "'speed_mps' must be positive"),
    ("run speed-bumps --speed inf", "'speed_mps' must be finite"),
    ("run leg-step --out {d}", "is a directory"),
    ("run leg-step --out {d}/a_file/x.mcap", "cannot create folder"),
    ("ik --params {d}/not_utf8.toml 0 0 -0.98 0 0 0", "not UTF-8 text"),
    ("ik --params /nonexistent.toml 0 0 -0.98 0 0 0", "file not found"),
    ("ik 5 0 -0.98 0 0 0", "pose unreachable: L1 = 4.967 m"),
    ("ik 0 0 -0.98 0 0 inf", "not a finite number"),
    ("fk 100 100 100 100 100 100", "lengths unreachable: L1 = 100 m"),
    ("fk 1 1 1 1 1 nan", "not a finite number"),
    ("fk 0.99 0.99 0.99 0.99 0.99 0.99 --guess 0 0 0.9 0 0 0", "outside the controller's"),
    ("geometry --samples -1", "--samples must be >= 0"),
    ("params --set mpc.np=abc", "'mpc.np' must be an integer"),
    ("busload --period 0", "--period must be positive"),
    ("busload --period inf", "--period must be positive and finite"),
    ("busload --bitrate 0", "--bitrate must be positive"),
    ("dbc -o {d}", "cannot write"),
    ("reproduce --workers 0 -o {d}/rep", "--workers must be at least 1"),
    ("reproduce --workers -1 -o {d}/rep", "--workers must be at least 1"),
    ("reproduce -o {d}/a_file", "exists and is not a folder"),
    ("deploy --safe-cycles 0 --bus leg0=virtual:x", "--safe-cycles must be at least 1"),
    ("deploy --duration inf --bus leg0=virtual:x", "--duration must be positive, finite"),
    ("deploy --bus leg0=nosuch:x", "unknown python-can interface 'nosuch'"),
    ("deploy --bus leg9=socketcan:can0", "unknown bus 'leg9'"),
    ("deploy --bus leg0=socketcan:can0,serial", "is not KEY=VALUE"),
    ("deploy --can-config {d}/not_utf8.ini", "not a python-can configuration"),
    ("deploy --can-config /nonexistent.ini", "file not found"),
    ("deploy --scenario speed-bumps --bus leg0=virtual:x", "not deployable"),
    ("deploy --set plant.x=1 --bus leg0=virtual:x", "deploy has no plant settings"),
    ("deploy --bus leg0=virtual:x --out {d}", "is a directory"),
    ("deploy --bus leg0=socketcand:127.0.0.1:1 --dry-run", "cannot connect"),
    ("plant-serve --port 70000", "not a TCP port"),
    ("plant-serve --host 0.0.0.0", "binds the loopback address 127.0.0.1 only"),
    ("plant-serve --duration inf", "--duration must be positive, finite"),
    ("plant-serve --seed -1", "--seed must be a non-negative integer"),
    ("plant-serve --set mpc.np=3", "plant-serve has no firmware settings"),
    ("plant-serve --set plant.sim.substep_us=300", "does not divide"),
    ("plant-serve --plant xyz", "invalid choice: 'xyz'"),
    ("bench nosuch", "unknown benchmark group 'nosuch'"),
    ("scenarios --nosuch", "unrecognized arguments"),
    ("log info {d}/corrupt.mcap", "corrupt.mcap: "),
    ("log info /nonexistent.mcap", "no such file"),
    ("log info {d}/not_utf8.toml", "not an MCAP file"),
    ("log cat {d}/good.mcap --start inf", "expected seconds >= 0"),
    ("log cat {d}/good.mcap --start nan", "expected seconds >= 0"),
    ("log cat {d}/good.mcap --end -1", "expected seconds >= 0"),
    ("log report {d}/corrupt.mcap", "corrupt.mcap: "),
    ("log candump {d}/corrupt.mcap", "corrupt.mcap: "),
    ("log plot {d}/good.mcap /nosuch.topic", "no such topic"),
    ("log compare {d}/good.mcap {d}/corrupt.mcap", "corrupt.mcap: "),
    ("margin --ident bogus=1", "unknown key 'bogus'"),
    ("margin --ident periods=1", "'periods' must be >= 2"),
    ("margin --ident directions=[\"q\"]", "'directions' unknown"),
    ("margin hold", "unknown key 'terrain'"),
    ("margin --seed -1", "--seed must be"),
]


@pytest.mark.parametrize("argv, fragment", CORPUS, ids=[c[0] for c in CORPUS])
def test_bad_input_is_one_line_exit_2_and_nothing_written(argv, fragment, files, capsys,
                                                         tmp_path):
    args = [a.replace("{d}", str(files)) for a in argv.split()]
    never = tmp_path / "never.mcap"
    if args[0] == "run" and "--out" not in args:
        args += ["--out", str(never)]
    try:
        status = main(args)
    except SystemExit as e:  # argparse's own usage errors
        status = e.code
    err = capsys.readouterr().err.strip()
    assert status == 2, err
    assert "\n" not in err and "Traceback" not in err, err
    assert err.startswith("wheelleg") and fragment in err, err
    assert not never.exists()  # nothing half-written


def test_log_doctor_without_jsonschema_says_not_checked(files, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "jsonschema", None)  # an import of it now fails
    import importlib

    import tools.logtools.doctor as doctor

    importlib.reload(doctor)
    try:
        main(["log", "doctor", str(files / "good.mcap")])
        assert "schemas" in (out := capsys.readouterr().out) and "not checked" in out
    finally:
        monkeypatch.undo()
        importlib.reload(doctor)
