"""Every `wheelleg log` tool refuses a missing, empty, truncated or non-MCAP file in one line."""

from __future__ import annotations

import pytest

from tools.cli import main
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder

BAD = {
    "missing": "no such file",
    "empty": "empty file",
    "not_mcap": "not an MCAP file",
    "truncated": "truncated MCAP log",
    "directory": "is a directory",
    "magic_only": "truncated MCAP log",
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    good = d / "good.mcap"
    with Recorder(good, metadata={"scenario": "x"}, flush_period_ns=15_000_000) as rec:
        record_cycles(rec, SyntheticRobot(seed=1), 20)
    data = good.read_bytes()
    (d / "empty.mcap").write_bytes(b"")
    (d / "not_mcap.mcap").write_text("timestamp,value\n0,1\n")
    (d / "truncated.mcap").write_bytes(data[: len(data) // 2])
    (d / "magic_only.mcap").write_bytes(data[:8])
    (d / "directory.mcap").mkdir()
    return d, good


def _argv(tool, bad, good, out):
    return {
        "info": ["info", bad],
        "cat": ["cat", bad],
        "plot": ["plot", bad, "/plant/truth.body_pose.2", "-o", out + ".png"],
        "candump": ["candump", bad],
        "report": ["report", bad, "-o", out],
        "compare_a": ["compare", bad, good],
        "compare_b": ["compare", good, bad],
        "doctor": ["doctor", bad],
        "recover": ["recover", bad, "-o", out + ".mcap"],
    }[tool]


TOOLS = ["info", "cat", "plot", "candump", "report", "compare_a", "compare_b", "doctor", "recover"]


@pytest.mark.parametrize("kind", sorted(BAD))
@pytest.mark.parametrize("tool", TOOLS)
def test_bad_file_gets_one_clear_line_and_exit_2(files, tool, kind, capsys, tmp_path):
    if tool == "recover" and kind == "truncated":
        pytest.skip("recovering a truncated file is recover's job (test_logtools_recover)")
    d, good = files
    bad = str(d / f"{kind}.mcap")
    code = main(["log", *_argv(tool, bad, str(good), str(tmp_path / "out"))])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("wheelleg log: error: ")
    assert BAD[kind] in lines[0] or (kind == "magic_only" and tool == "recover"
                                     and "nothing to recover" in lines[0])
    assert "Traceback" not in err
    assert not (tmp_path / "out.mcap").exists()  # nothing half-written


def test_unknown_topic_and_signal_are_one_line_each(files, capsys):
    _, good = files
    assert main(["log", "cat", str(good), "--topics", "/fw/nope"]) == 2
    err = capsys.readouterr().err
    assert "no topic '/fw/nope'" in err and "/plant/truth" in err
    assert main(["log", "plot", str(good), "/plant/truth.body_posee"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "no field 'body_posee'" in err and "body_pose[6]" in err and "distance_m" in err
    assert main(["log", "plot", str(good), "/plant/truth.body_pose.6"]) == 2
    assert "no field 'body_pose.6'" in capsys.readouterr().err
    assert main(["log", "cat", str(good), "--format", "csv", "--topics", "/fw/*", "/x*"]) == 2
    assert "no topic '/x*'" in capsys.readouterr().err


def test_a_corrupted_chunk_is_reported_not_raised(files, tmp_path, capsys):
    _, good = files
    from mcap.reader import make_reader

    with good.open("rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(good.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # in its compressed records
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    assert main(["log", "doctor", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "FAIL  chunk CRCs" in out
    assert main(["log", "cat", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "corrupt" in err and err.count("\n") == 1
