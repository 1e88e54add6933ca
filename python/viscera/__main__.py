# SPDX-License-Identifier: GPL-3.0-or-later
import sys

from viscera.cli import main

sys.exit(main())
