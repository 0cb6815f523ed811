"""Test-suite settings shared by every package's tests."""

import os

from hypothesis import settings

# Property tests draw the same examples on every run (CI, a clean checkout, a colleague's machine),
# so a red suite is reproducible; `HYPOTHESIS_PROFILE=explore` draws fresh ones to hunt for cases.
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
