// SPDX-License-Identifier: GPL-3.0-or-later
// Tools, poses and trajectories (tool.hpp).
#include "viscera/tool.hpp"
