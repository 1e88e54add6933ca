// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The whole public API of the viscera core.
#include "viscera/buffer.hpp"
#include "viscera/change.hpp"
#include "viscera/live_mesh.hpp"
#include "viscera/meshes.hpp"
#include "viscera/model.hpp"
#include "viscera/multires.hpp"
#include "viscera/quality.hpp"
#include "viscera/simulate.hpp"
#include "viscera/state.hpp"
#include "viscera/step.hpp"
#include "viscera/surface_mesh.hpp"
#include "viscera/tet_mesh.hpp"
