# SPDX-License-Identifier: GPL-3.0-or-later
"""Test-wide settings, before any test imports viscera."""

import os

# an engine lock taken with the GIL held raises (src/python/bindings.cpp), here and in the subprocesses
# the tests start, so that a binding that forgot to release the GIL fails its tests without a race
os.environ["VISCERA_CHECK_GIL"] = "1"
