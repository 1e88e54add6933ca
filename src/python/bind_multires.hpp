// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Bindings of online multiresolution (bind_multires.cpp), called from the module's definition.

#include <nanobind/nanobind.h>

namespace viscera {
void bind_multires(nanobind::module_& m);
}
