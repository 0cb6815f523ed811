"""`wheelleg log plot`: signals resolve against schemas; long series are decimated per pixel."""

from __future__ import annotations

import numpy as np

from tools.cli import main
from tools.logtools.plot import envelope
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder


def test_envelope_keeps_every_extreme_and_shrinks_to_the_buckets():
    rng = np.random.default_rng(0)
    t = np.arange(200_000, dtype=np.int64) * 1000
    y = rng.normal(0, 1, t.size)
    y[123_457] = 50.0  # a one-sample spike must survive
    y[7] = -40.0
    y[500] = np.nan  # ignored within its bucket
    tx, yx = envelope(t, y, 1000)
    assert len(tx) == len(yx) == 2000
    assert np.nanmax(yx) == 50.0 and np.nanmin(yx) == -40.0
    assert not np.isnan(yx).any()
    assert np.all(np.diff(tx) >= 0)
    short_t, short_y = envelope(t[:100], y[:100], 1000)
    assert short_t is t[:100].base or np.array_equal(short_y, y[:100])


def test_plot_writes_a_png_of_the_signals(tmp_path, capsys):
    log = tmp_path / "run.mcap"
    with Recorder(log, metadata={"scenario": "p"}) as rec:
        record_cycles(rec, SyntheticRobot(seed=2), 50)
    out = tmp_path / "p.png"
    assert main(["log", "plot", str(log), "/plant/truth.body_pose.2",
                 "/fw/leg0/estimate.strut_forces", "/fw/leg1/control.f_target",
                 "-o", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert "3 signals" in capsys.readouterr().out
    assert main(["log", "plot", str(log), "/fw/mode.mode", "-o", str(out)]) == 2
    assert "is text, not a number" in capsys.readouterr().err
    assert main(["log", "plot", str(log), "/plant/truth", "-o", str(out)]) == 2
    assert "names a topic, add a field: t_ns, body_pose[6]" in capsys.readouterr().err
