// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Bindings of the surface mesher (include/viscera/surface_mesh.hpp) and of tet quality
// (include/viscera/quality.hpp), added to the module by bindings.cpp.

#include <nanobind/nanobind.h>

void bind_surface(nanobind::module_& m);
