"""A settings dataclass is read from its TOML file with the declared units and bounds."""

from dataclasses import dataclass

import pytest

from hal.errors import ConfigError
from tools.settings_file import load_settings, setting


@dataclass(frozen=True)
class _Demo:
    rate_hz: float = setting("view.rate_hz", "Hz", positive=True)
    height_m: float = setting("view.height_mm", "mm", positive=True)
    retries: int = setting("engine.retries", min=0)


GOOD = "[view]\nrate_hz = 20\nheight_mm = 150.0\n\n[engine]\nretries = 2\n"


def _load(tmp_path, text):
    p = tmp_path / "demo.toml"
    p.write_text(text)
    return load_settings(_Demo, p)


def test_fields_are_read_typed_and_mm_becomes_m(tmp_path):
    d = _load(tmp_path, GOOD)
    assert d == _Demo(20.0, 0.15, 2)
    assert type(d.rate_hz) is float and type(d.retries) is int


@pytest.mark.parametrize(("text", "message"), [
    (GOOD + "bogus = 1\n", "engine.bogus' is not a known parameter"),
    (GOOD + "[extra]\n", "'extra' is not a known parameter"),
    (GOOD.replace("retries = 2", "retries = -1"), "engine.retries"),
    (GOOD.replace("rate_hz = 20", "rate_hz = 0"), "view.rate_hz' must be positive"),
    (GOOD.replace("retries = 2", "retries = 2.5"), "must be an integer"),
    (GOOD.replace("height_mm = 150.0\n", ""), "view.height_mm' is missing"),
    ("[view]\nrate_hz = 1\nheight_mm = 1\n", "'engine' is missing"),
])
def test_a_bad_file_is_one_line_naming_file_and_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message) as e:
        _load(tmp_path, text)
    assert "demo.toml" in str(e.value) and "\n" not in str(e.value)
