"""`--set` text written from values parses back to the same values."""

import math

import pytest

from hal.config import parse_override
from hal.errors import ConfigError
from tools.set_text import assignment, toml_literal

VALUES = [True, False, 0, -7, 0.1, 1e-300, 2.5e17, "adaptive", 'a "quoted" \\ path/ü.csv',
          [1.0, 2, "x"], []]


@pytest.mark.parametrize("value", VALUES, ids=repr)
def test_a_written_value_parses_back_to_itself(value):
    key, back = parse_override(assignment("scenario.terrain", value))
    assert key == "scenario.terrain"
    assert back == value and type(back) is type(value)


def test_non_finite_floats_round_trip():
    assert parse_override(assignment("k", math.inf))[1] == math.inf
    assert math.isnan(parse_override(assignment("k", math.nan))[1])


def test_a_value_toml_cannot_hold_is_one_config_error():
    with pytest.raises(ConfigError, match="cannot write"):
        toml_literal({"a": 1})
