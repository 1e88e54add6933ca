# SPDX-License-Identifier: GPL-3.0-or-later
"""Scenarios: whole simulations of an instrument and an organ, with their figures and numbers."""
