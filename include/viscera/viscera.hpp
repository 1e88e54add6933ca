// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The whole public API of viscera: the core (model, state, steps, mesh changes), the live mesh and
// its multiresolution, the instruments and their interaction with the tissue. (CGAL stays inside
// the libraries: no header here includes it.)
#include "viscera/buffer.hpp"
#include "viscera/change.hpp"
#include "viscera/collide.hpp"
#include "viscera/concurrency.hpp"
#include "viscera/contact.hpp"
#include "viscera/contact_loop.hpp"
#include "viscera/id_map.hpp"
#include "viscera/interaction.hpp"
#include "viscera/interrupt.hpp"
#include "viscera/live_mesh.hpp"
#include "viscera/meshes.hpp"
#include "viscera/model.hpp"
#include "viscera/multires.hpp"
#include "viscera/quality.hpp"
#include "viscera/refine_benchmark.hpp"
#include "viscera/simulate.hpp"
#include "viscera/state.hpp"
#include "viscera/step.hpp"
#include "viscera/surface_mesh.hpp"
#include "viscera/surface_tree.hpp"
#include "viscera/tet_mesh.hpp"
#include "viscera/tool.hpp"
#include "viscera/tool_refinement.hpp"
