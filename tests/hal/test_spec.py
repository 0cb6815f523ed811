"""hal/spec.py: the specs of a DBC parsed once are read back from their cache, equal to a parse;
a corrupt entry parses again, a bad DBC is never cached, another text is another entry."""

import pytest

from hal import spec
from hal.errors import ProtocolError
from hal.spec import DEFAULT_DBC, parse_specs

TEXT = DEFAULT_DBC.read_text()


@pytest.fixture
def entries(tmp_path, monkeypatch):
    """The cache's entries go to `tmp_path` (one file per text, as `_spec_cache` names them)."""
    real = spec._spec_cache
    monkeypatch.setattr(spec, "_spec_cache", lambda text: tmp_path / real(text).name)
    return tmp_path


def _no_parse(text, source):
    raise AssertionError("parsed again")


def test_the_cached_specs_equal_the_parse_and_are_read_without_parsing(entries, monkeypatch):
    parsed = spec._parse_specs(TEXT, "dbc")
    assert parse_specs(TEXT, "dbc") == parsed
    assert len(list(entries.iterdir())) == 1
    monkeypatch.setattr(spec, "_parse_specs", _no_parse)
    again = parse_specs(TEXT, "dbc")
    choices = [sg.choices for m in again for sg in m.signals if sg.choices]
    assert again == parsed and choices and all(isinstance(c[0], tuple) for c in choices)


def test_a_corrupt_entry_parses_again(entries):
    first = parse_specs(TEXT, "dbc")
    (entry,) = entries.iterdir()
    entry.write_text('[{"name": "CUT')
    assert parse_specs(TEXT, "dbc") == first


def test_a_bad_dbc_is_never_cached_and_another_text_is_another_entry(entries):
    with pytest.raises(ProtocolError):
        parse_specs("BO_ this is not a dbc", "bad")
    assert not list(entries.iterdir())
    parse_specs(TEXT, "dbc")
    parse_specs(TEXT + "\n", "dbc")
    assert len(list(entries.iterdir())) == 2
