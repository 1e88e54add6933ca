// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Bindings of online multiresolution (bind_multires.cpp), called from the module's definition, and
// the C++ object behind viscera.Multiresolution (bind_collide.cpp refines its mesh at a tool).

#include <mutex>
#include <vector>

#include <nanobind/nanobind.h>

#include "viscera/interaction.hpp"
#include "viscera/multires.hpp"

namespace viscera {

void bind_multires(nanobind::module_& m);

// what one Multiresolution call did, as Python sees it (inserted, split, removed, refused and why, ...)
nanobind::dict stats_dict(const OperationStats& stats);

// the C++ object with a record of its changes (for Python, which cannot take a callback under the
// Multiresolution's mutex safely)
struct PyMultires {
  struct Recorded {
    MeshChange change;
    ChangeMaps maps;
  };
  std::mutex record_mutex;
  std::vector<Recorded> recorded;
  bool recording = false;
  // interactions whose surface trees follow every change (read and changed under the
  // Multiresolution's mutex, by on_change and _interaction), and their Python objects with their
  // models and states, which this object keeps alive (changed with the GIL held)
  std::vector<Interaction*> followers;
  std::vector<nanobind::object> kept;
  Multiresolution multires;

  PyMultires(Model& model, std::vector<State*> states, const LiveMeshOptions& mesh, const TransferOptions& transfer)
      : multires(model, std::move(states), mesh, transfer) {
    multires.on_change = [this](const MeshChange& c, const ChangeMaps& m) {
      {  // (first: a follower that throws leaves the change recorded)
        std::lock_guard guard(record_mutex);
        if (recording) recorded.push_back({c, m});
      }
      for (Interaction* follower : followers) follower->update(c, m);
    };
  }
};


}  // namespace viscera
