// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Bindings of tools, trajectories, the box-triangle queries and the split step of a tissue and a
// tool (bind_collide.cpp), called from the module's definition.

#include <nanobind/nanobind.h>

namespace viscera {
void bind_collide(nanobind::module_& m);
}
