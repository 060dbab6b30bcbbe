"""A plug-in module whose import fails (tests/test_open_testbed.py)."""

import a_package_that_is_not_installed  # noqa: F401
