# SPDX-License-Identifier: GPL-3.0-or-later
"""``viscera scenario organ``: the command of the organ scenario (see viscera.scenario.organ)."""

from viscera.scenario.organ import add_arguments, main_run as run, outputs  # noqa: F401
