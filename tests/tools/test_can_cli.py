"""`wheelleg dbc` and `wheelleg busload` (tools/commands/dbc.py, busload.py)."""

import json

import cantools
import pytest

from tools.cli import main


def test_dbc_written_with_o_loads_in_cantools(tmp_path, capsys):
    out = tmp_path / "wheelleg.dbc"
    assert main(["dbc", "-o", str(out)]) == 0
    db = cantools.database.load_file(out)
    assert db.get_message_by_frame_id(0x181).name == "CYL1_TPDO"
    assert db.get_message_by_frame_id(0x080).length == 0
    assert len(db.messages) == 29
    assert list(tmp_path.iterdir()) == [out]  # no temporary left behind


def test_dbc_to_stdout_is_the_same_text(tmp_path, capsys):
    assert main(["dbc"]) == 0
    text = capsys.readouterr().out
    assert text.startswith('VERSION "wheelleg-protocol-1"')
    assert cantools.database.load_string(text, database_format="dbc").get_message_by_name(
        "IMU_GYRO"
    )


def test_dbc_to_a_missing_folder_is_one_error_line(tmp_path, capsys):
    assert main(["dbc", "-o", str(tmp_path / "no" / "x.dbc")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wheelleg dbc: error:") and err.count("\n") == 1


def test_busload_hardware_profile_is_within_the_limit(capsys):
    assert main(["busload", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["ok"] and out["bitrate"] == 1_000_000
    buses = {b["bus"]: b for b in out["buses"]}
    assert set(buses) == {"leg0", "leg1", "leg2", "leg3", "body"}
    assert all(b["load_pct"] <= 60.0 for b in buses.values())
    tpdo = next(f for f in buses["leg0"]["frames"] if f["name"] == "CYL1_TPDO")
    assert tpdo["bits"] == 135 and tpdo["per_s"] == pytest.approx(1 / 0.003)
    # hand calculation of one leg bus (see docs/protocol.md)
    per_s = (55 + 6 * 135 + 6 * 95) / 0.003 + 6 * 65 / 0.1
    assert buses["leg0"]["load_pct"] == pytest.approx(per_s / 1e4)


def test_busload_paper_profile_says_which_buses_cannot_be_carried(capsys):
    assert main(["busload", "--period", "0.0005"]) == 1
    out = capsys.readouterr().out
    for leg in range(4):
        assert f"leg{leg}" in out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.strip().startswith(("leg", "body"))}
    assert "cannot be carried" in lines["leg0"] and "ok" in lines["body"]
    assert "over the 60 % limit: leg0, leg1, leg2, leg3" in out


def test_busload_rejects_a_bad_period(capsys):
    assert main(["busload", "--period", "0"]) == 2
    assert "--period must be positive" in capsys.readouterr().err
