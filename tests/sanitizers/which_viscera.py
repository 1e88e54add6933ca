# SPDX-License-Identifier: GPL-3.0-or-later
"""which_viscera.py BUILD_DIR: prints which viscera this python imports; fails unless it is the
sanitized one of BUILD_DIR (its _viscera module from BUILD_DIR, a sanitizer runtime mapped)."""

import os
import sys

import viscera
import viscera._viscera as native

build = os.path.realpath(sys.argv[1])
print(f"viscera:          {viscera.__file__}")
print(f"viscera._viscera: {native.__file__}")
runtimes = sorted({line.split()[-1] for line in open("/proc/self/maps")
                   if os.path.basename(line.split()[-1]).startswith(("libasan", "libtsan", "libubsan"))})
print(f"sanitizer runtimes: {' '.join(runtimes) or 'none'}")
if not os.path.realpath(native.__file__).startswith(build + os.sep) or not runtimes:
    sys.exit(f"not the sanitized module of {build}")
