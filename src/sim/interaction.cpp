// SPDX-License-Identifier: GPL-3.0-or-later
// The split step of a tissue and a tool (interaction.hpp).
