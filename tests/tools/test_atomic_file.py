"""An output file appears only when complete; a failure leaves nothing half-written."""

import pytest

from tools.atomic_file import PART_SUFFIX, atomic_output
from tools.errors import LogFileError


def test_the_file_appears_when_the_block_ends(tmp_path):
    out = tmp_path / "a.log"
    with atomic_output(out, "w") as fh:
        fh.write("one\n")
        assert not out.exists()  # only the temporary file while writing
    assert out.read_text() == "one\n"
    assert not (tmp_path / ("a.log" + PART_SUFFIX)).exists()


def test_an_error_leaves_the_old_file_and_no_temporary(tmp_path):
    out = tmp_path / "a.log"
    out.write_text("old")
    with pytest.raises(LogFileError, match=r"^in\.mcap: corrupt chunk$"), \
            atomic_output(out, "w") as fh:
        fh.write("half")
        raise LogFileError("in.mcap: corrupt chunk")  # the input's error (an OSError) unchanged
    assert out.read_text() == "old"
    assert list(tmp_path.iterdir()) == [out]


def test_an_unwritable_place_is_one_line_naming_the_output(tmp_path):
    out = tmp_path / "no-such-folder" / "a.log"
    with pytest.raises(LogFileError, match=f"{out}: cannot write"), atomic_output(out):
        pass
