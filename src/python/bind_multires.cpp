// SPDX-License-Identifier: GPL-3.0-or-later
// Bindings of online multiresolution (multires.hpp): the C++ class `_Multiresolution`, which the
// Python class viscera.Multiresolution wraps (argument checks, keeping the model and states alive).

#include "bind_multires.hpp"

#include "convert.hpp"
#include "interrupt.hpp"

#include <algorithm>
#include <cstring>
#include <memory>
#include <mutex>
#include <shared_mutex>
#include <string>
#include <vector>

#include <nanobind/eigen/dense.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/function.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "viscera/interaction.hpp"
#include "viscera/refine_benchmark.hpp"
#include "viscera/viscera.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace viscera {

namespace {

using python::adopt;
using python::IdRows, python::Ids, python::Points;

std::vector<Eigen::Vector3d> points_of(const Points& p) {
  if (p.shape(1) != 3) throw std::invalid_argument("points must have shape (n, 3)");
  std::vector<Eigen::Vector3d> out(p.shape(0));
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = Eigen::Vector3d(p(i, 0), p(i, 1), p(i, 2));
  return out;
}

// (the GIL held) a call's budget, which Ctrl-C ends (see interrupt.hpp): the call then raises
// KeyboardInterrupt (done_with) once it has let go of its locks
Budget budget_of(long max_operations, double max_microseconds) {
  Budget b;
  if (max_operations >= 0) b.max_operations = max_operations;
  b.max_microseconds = max_microseconds;
  b.interrupted = python::python_interrupt();
  return b;
}

// f(live mesh) under the Multiresolution's mutex, the GIL released while waiting for it
template <class F>
auto read(const PyMultires& p, F&& f) {
  python::ReleaseGil release;
  return p.multires.inspect(std::forward<F>(f));
}

nb::dict done_with(const OperationStats& s) {
  if (s.interrupted) python::raise_interrupt();
  return stats_dict(s);
}

nb::dict slots_dict(const SlotChanges& s) {
  nb::dict d;
  std::vector<int> moved;
  for (const auto& [a, b] : s.moved) {
    moved.push_back(a);
    moved.push_back(b);
  }
  d["removed"] = adopt(std::vector<int>(s.removed), {s.removed.size()});
  d["moved"] = adopt(std::move(moved), {s.moved.size(), 2});
  d["added"] = adopt(std::vector<int>(s.added), {s.added.size()});
  return d;
}

// the slot maps of a change
nb::dict maps_dict(const ChangeMaps& maps) {
  nb::dict d;
  d["vertex_slots"] = slots_dict(maps.vertices);
  d["tet_slots"] = slots_dict(maps.tets);
  d["spring_slots"] = slots_dict(maps.springs);
  // the relaxation's targets, per state (Transfer::relax; empty otherwise)
  auto per_state = [](const std::vector<Eigen::Vector3d>& a, std::size_t n) {
    const std::size_t states = n ? a.size() / n : 0;
    std::vector<double> flat;
    for (const Eigen::Vector3d& x : a) flat.insert(flat.end(), x.data(), x.data() + 3);
    return adopt(std::move(flat), {states, n, 3});
  };
  d["accelerations"] = per_state(maps.accelerations, maps.vertices.added.size());
  d["ring"] = adopt(std::vector<std::uint64_t>(maps.ring));
  d["ring_accelerations"] = per_state(maps.ring_accelerations, maps.ring.size());
  return d;
}

// one recorded change, as Python sees it
nb::dict change_dict(const MeshChange& c, const ChangeMaps& maps) {
  nb::dict d;
  std::vector<std::uint64_t> ids, sources, tets, faces;
  std::vector<double> positions, weights;
  for (const AddedVertex& v : c.added_vertices) {
    ids.push_back(v.id);
    for (int a = 0; a < 3; ++a) positions.push_back(v.rest_position[a]);
    for (int a = 0; a < 4; ++a) {
      sources.push_back(v.sources[static_cast<std::size_t>(a)]);
      weights.push_back(v.weights[static_cast<std::size_t>(a)]);
    }
  }
  const std::size_t nv = ids.size();
  d["added_vertices"] = adopt(std::move(ids), {nv});
  d["added_rest_positions"] = adopt(std::move(positions), {nv, 3});
  d["added_sources"] = adopt(std::move(sources), {nv, 4});
  d["added_weights"] = adopt(std::move(weights), {nv, 4});
  d["removed_vertices"] = adopt(std::vector<std::uint64_t>(c.removed_vertices), {c.removed_vertices.size()});
  d["removed_tets"] = adopt(std::vector<std::uint64_t>(c.removed_tets), {c.removed_tets.size()});
  std::vector<std::uint64_t> tet_ids;
  for (const AddedTet& t : c.added_tets) {
    tet_ids.push_back(t.id);
    tets.insert(tets.end(), t.vertices.begin(), t.vertices.end());
  }
  d["added_tet_ids"] = adopt(std::move(tet_ids), {c.added_tets.size()});
  d["added_tets"] = adopt(std::move(tets), {c.added_tets.size(), 4});
  d["removed_faces"] = adopt(std::vector<std::uint64_t>(c.removed_faces), {c.removed_faces.size()});
  std::vector<std::uint64_t> face_ids;
  for (const BoundaryFace& f : c.added_faces) {
    face_ids.push_back(f.id);
    faces.insert(faces.end(), f.vertices.begin(), f.vertices.end());
  }
  d["added_face_ids"] = adopt(std::move(face_ids), {c.added_faces.size()});
  d["added_faces"] = adopt(std::move(faces), {c.added_faces.size(), 3});
  d.attr("update")(maps_dict(maps));
  return d;
}

}  // namespace

nb::dict stats_dict(const OperationStats& s) {
  nb::dict d;
  d["inserted"] = s.inserted;
  d["split"] = s.split;
  d["removed"] = s.removed;
  d["refused"] = s.refused;
  nb::dict why;
  why["outside"] = s.outside;
  why["duplicate"] = s.duplicate;
  why["too_close"] = s.too_close;
  why["boundary_conflict"] = s.boundary_conflict;
  why["flat"] = s.flat;
  why["removal_flat"] = s.removal_flat;
  why["reference"] = s.reference;
  why["unknown"] = s.unknown;
  why["removal_conflict"] = s.removal_conflict;
  why["has_force"] = s.has_force;
  d["refused_by_reason"] = why;
  d["microseconds"] = s.microseconds;
  d["mesh_microseconds"] = s.mesh_microseconds;
  d["model_microseconds"] = s.model_microseconds;
  d["locked_microseconds"] = s.locked_microseconds;
  d["longest_lock_microseconds"] = s.longest_lock_microseconds;
  d["complete"] = s.complete;
  d["added_vertices"] = adopt(std::vector<std::uint64_t>(s.added_vertices), {s.added_vertices.size()});
  return d;
}

void bind_multires(nb::module_& m) {
  m.def(
      "renumber",
      [](Model& model, std::vector<State*> states) {
        ChangeMaps maps;
        {
          python::ReleaseGil release;
          maps = renumber(model, states);
        }
        return maps_dict(maps);
      },
      "model"_a, "states"_a,
      "Renumbers the model's slots in a spatially coherent order (vertices by the Morton code of their rest "
      "positions [m], tets and springs by their vertices) and carries the given states along; ids and values "
      "stay with their elements. Returns the slot maps (vertex_slots, tet_slots, spring_slots: moved (before, "
      "after)). The model and the given states get a new topology (other states must be reset; views go stale).");
  m.def(
      "_apply_change",  // (viscera.apply_change checks and converts the record)
      [](Model& model, std::vector<State*> states, const Ids& added_ids, const Points& positions, const IdRows& sources,
         const Points& weights, const Ids& removed_vertices, const Ids& removed_tets, const Ids& added_tet_ids,
         const IdRows& added_tets, const std::string& transfer, int relax_sweeps, int ring_sweeps) {
        const std::size_t nv = added_ids.shape(0), nt = added_tet_ids.shape(0);
        if (positions.shape(0) != nv || positions.shape(1) != 3 || sources.shape(0) != nv || sources.shape(1) != 4 ||
            weights.shape(0) != nv || weights.shape(1) != 4 || added_tets.shape(0) != nt || added_tets.shape(1) != 4)
          throw std::invalid_argument("apply_change: the added vertices' and tets' arrays disagree in shape");
        MeshChange c;
        for (std::size_t i = 0; i < nv; ++i) {
          AddedVertex v;
          v.id = added_ids(i);
          v.rest_position = Eigen::Vector3d(positions(i, 0), positions(i, 1), positions(i, 2));
          for (std::size_t a = 0; a < 4; ++a) v.sources[a] = sources(i, a), v.weights[a] = weights(i, a);
          c.added_vertices.push_back(v);
        }
        c.removed_vertices.assign(removed_vertices.data(), removed_vertices.data() + removed_vertices.shape(0));
        c.removed_tets.assign(removed_tets.data(), removed_tets.data() + removed_tets.shape(0));
        for (std::size_t j = 0; j < nt; ++j) {
          AddedTet t;
          t.id = added_tet_ids(j);
          for (std::size_t a = 0; a < 4; ++a) t.vertices[a] = added_tets(j, a);
          c.added_tets.push_back(t);
        }
        TransferOptions o;
        o.transfer = transfer_from_name(transfer);
        o.relax_sweeps = relax_sweeps;
        o.ring_sweeps = ring_sweeps;
        o.validate();
        ChangeMaps maps;
        {
          python::ReleaseGil release;
          maps = apply_change(model, states, c, o);
        }
        return maps_dict(maps);
      },
      "model"_a, "states"_a, "added_ids"_a, "positions"_a, "sources"_a, "weights"_a, "removed_vertices"_a,
      "removed_tets"_a, "added_tet_ids"_a, "added_tets"_a, "transfer"_a, "relax_sweeps"_a, "ring_sweeps"_a);
  m.def(
      "relax_vertices",
      [](Model& model, std::vector<State*> states, const std::vector<std::uint64_t>& vertex_ids, nb::handle accelerations,
         int sweeps, bool no_energy_gain) {
        const auto a = python::to_reals<3>(accelerations, "accelerations");
        if (static_cast<std::size_t>(a.rows()) != states.size() * vertex_ids.size())
          throw std::invalid_argument("relax_vertices: accelerations must have one row per state and vertex (" +
                                      std::to_string(states.size() * vertex_ids.size()) + "), got " +
                                      std::to_string(a.rows()));
        std::vector<Eigen::Vector3d> targets;
        for (Eigen::Index k = 0; k < a.rows(); ++k) targets.emplace_back(a(k, 0), a(k, 1), a(k, 2));
        python::ReleaseGil release;
        relax_vertices(model, states, vertex_ids, targets, sweeps, no_energy_gain);
      },
      "model"_a, "states"_a, "vertex_ids"_a, "accelerations"_a, "sweeps"_a, "no_energy_gain"_a = false,
      "Relaxes the given vertices (persistent ids; removed ones skipped) of every state to their local dynamic "
      "equilibrium, every other vertex held: the elastic, damping and gravity forces on each give it the acceleration "
      "[m/s^2] given for it (rows (#states x #ids, 3), state s's vertex k at s * #ids + k; zero: the static "
      "equilibrium). Gauss-Seidel sweeps of 3 x 3 Newton steps, each at most a quarter of the vertex's shortest spring. "
      "With no_energy_gain, a state's relaxation that leaves more potential energy [J] around the vertices than it found "
      "is undone (unless a step came in between). For a model that has had a local change (a Multiresolution's).");
  m.def(
      "_time_refinement",
      [](const Model& model, int samples, int states, double step, std::uint64_t seed) {
        RefineTimings t;
        {
          python::ReleaseGil release;
          t = time_refinement(model, samples, states, step, seed);
        }
        nb::dict d;
        d["tets"] = t.tets;
        d["vertices"] = t.vertices;
        d["states"] = t.states;
        const std::size_t n = t.insert_us.size();
        d["insert_us"] = adopt(std::move(t.insert_us), {n});
        d["remove_us"] = adopt(std::move(t.remove_us), {n});
        d["bare_insert_us"] = adopt(std::move(t.bare_insert_us), {n});
        d["bare_remove_us"] = adopt(std::move(t.bare_remove_us), {n});
        d["insert_mesh_us"] = adopt(std::move(t.insert_mesh_us), {n});
        d["insert_model_us"] = adopt(std::move(t.insert_model_us), {n});
        d["remove_mesh_us"] = adopt(std::move(t.remove_mesh_us), {n});
        d["remove_model_us"] = adopt(std::move(t.remove_model_us), {n});
        d["insert_locked_us"] = adopt(std::move(t.insert_locked_us), {n});
        d["remove_locked_us"] = adopt(std::move(t.remove_locked_us), {n});
        d["insert_longest_lock_us"] = adopt(std::move(t.insert_longest_lock_us), {n});
        d["remove_longest_lock_us"] = adopt(std::move(t.remove_longest_lock_us), {n});
        return d;
      },
      "model"_a, "samples"_a, "states"_a, "step"_a, "seed"_a,
      "Latencies [us] of insert + remove through Multiresolution beside the bare CGAL operations (see "
      "refine_benchmark.hpp).");

  nb::class_<PyMultires>(m, "_Multiresolution")
      .def(
          "__init__",
          [](PyMultires* self, Model& model, std::vector<State*> states, double min_edge_length, int max_split_depth,
             const std::string& transfer, int relax_sweeps, int ring_sweeps, int batch_sweeps) {
            LiveMeshOptions mesh;
            mesh.min_edge_length = min_edge_length;
            mesh.max_split_depth = max_split_depth;
            TransferOptions t;
            t.transfer = transfer_from_name(transfer);
            t.relax_sweeps = relax_sweeps;
            t.ring_sweeps = ring_sweeps;
            t.batch_sweeps = batch_sweeps;
            python::ReleaseGil release;
            new (self) PyMultires(model, std::move(states), mesh, t);
          },
          "model"_a, "states"_a, "min_edge_length"_a, "max_split_depth"_a, "transfer"_a, "relax_sweeps"_a, "ring_sweeps"_a,
          "batch_sweeps"_a)
      .def("attach", [](PyMultires& p, State& s) { p.multires.attach(s); }, nb::call_guard<python::ReleaseGil>())
      .def("detach",
           [](PyMultires& p, const State& s) {
             read(p, [&](const LiveMesh&) {
               for (const Interaction* i : p.followers)
                 if (&i->state() == &s)
                   throw std::invalid_argument("detach: an Interaction on this state follows this mesh (it would miss the changes)");
             });
             python::ReleaseGil release;
             p.multires.detach(s);
           })
      .def_prop_rw(
          // (the GIL released while waiting for a running call, whose on_change may need it)
          "transfer",
          [](const PyMultires& p) {
            python::ReleaseGil release;
            return std::string(name(p.multires.transfer().transfer));
          },
          [](PyMultires& p, const std::string& s) {
            const Transfer how = transfer_from_name(s);
            python::ReleaseGil release;
            TransferOptions t = p.multires.transfer();
            t.transfer = how;
            p.multires.set_transfer(t);
          })
      .def(
          "insert",
          [](PyMultires& p, const Points& points, const std::string& mode, double min_edge, long max_operations, double max_us) {
            const std::vector<Eigen::Vector3d> x = points_of(points);
            if (mode != "point" && mode != "refinement") throw std::invalid_argument("mode must be 'point' or 'refinement'");
            const LiveMesh::Mode m = mode == "point" ? LiveMesh::Mode::point : LiveMesh::Mode::refinement;
            const Budget budget = budget_of(max_operations, max_us);
            OperationStats s;
            {
              python::ReleaseGil release;
              s = p.multires.insert(x, budget, m, std::nullopt, min_edge);
            }
            return done_with(s);
          },
          "points"_a, "mode"_a, "min_edge"_a, "max_operations"_a, "max_microseconds"_a)
      .def(
          "remove",
          [](PyMultires& p, const Ids& ids, long max_operations, double max_us, std::optional<int> ring_sweeps) {
            const std::vector<std::uint64_t> v(ids.data(), ids.data() + ids.size());
            const Budget budget = budget_of(max_operations, max_us);
            OperationStats s;
            {
              python::ReleaseGil release;
              s = p.multires.remove(v, budget, ring_sweeps);
            }
            return done_with(s);
          },
          "vertex_ids"_a, "max_operations"_a, "max_microseconds"_a, "ring_sweeps"_a.none())
      .def(
          "refine_region",
          [](PyMultires& p, const Eigen::Vector3d& centre, double radius, double h, long max_operations, double max_us) {
            const Budget budget = budget_of(max_operations, max_us);
            OperationStats s;
            {
              python::ReleaseGil release;
              s = p.multires.refine_region(centre, radius, h, budget);
            }
            return done_with(s);
          },
          "centre"_a, "radius"_a, "h"_a, "max_operations"_a, "max_microseconds"_a)
      .def(
          "refine_quality",
          [](PyMultires& p, double bound, std::optional<nb::callable> bound_at, double min_edge_fraction, long max_operations,
             double max_us) {
            QualityOptions q;
            q.radius_edge_bound = bound;
            q.min_edge_fraction = min_edge_fraction;
            if (bound_at)  // (called under the mutex alone, which no thread waits for with the GIL held)
              q.bound_at = [f = *bound_at](const Eigen::Vector3d& x) {
                python::AcquireGil gil;
                const nb::object r = f(x);
                double b = 0.0;
                if (!nb::try_cast(r, b))
                  throw nb::type_error(("bound_at must return a real number a double holds, got " +
                                        std::string(nb::inst_name(r).c_str()))
                                           .c_str());
                return b;
              };
            const Budget budget = budget_of(max_operations, max_us);
            OperationStats s;
            {
              python::ReleaseGil release;
              s = p.multires.refine_quality(q, budget);
            }
            return done_with(s);
          },
          "radius_edge_bound"_a, "bound_at"_a.none(), "min_edge_fraction"_a, "max_operations"_a, "max_microseconds"_a)
      .def(
          "adapt",
          [](PyMultires& p, double h_min, double h_max, double slope, const Points& points, const Points& boxes,
             const Points& balls, double hysteresis, double min_edge_fraction, bool refine, bool coarsen, long max_operations,
             double max_us, std::optional<int> ring_sweeps) {
            SizingField f;
            f.h_min = h_min;
            f.h_max = h_max;
            f.slope = slope;
            f.points = points_of(points);
            if (boxes.shape(1) != 6) throw std::invalid_argument("boxes must have shape (n, 6): lo, hi");
            for (std::size_t i = 0; i < boxes.shape(0); ++i)
              f.boxes.push_back({{boxes(i, 0), boxes(i, 1), boxes(i, 2)}, {boxes(i, 3), boxes(i, 4), boxes(i, 5)}});
            if (balls.shape(1) != 4) throw std::invalid_argument("balls must have shape (n, 4): centre, radius");
            for (std::size_t i = 0; i < balls.shape(0); ++i) f.balls.push_back({{balls(i, 0), balls(i, 1), balls(i, 2)}, balls(i, 3)});
            AdaptOptions o;
            o.hysteresis = hysteresis;
            o.min_edge_fraction = min_edge_fraction;
            o.refine = refine;
            o.coarsen = coarsen;
            const Budget budget = budget_of(max_operations, max_us);
            OperationStats s;
            {
              python::ReleaseGil release;
              s = p.multires.adapt(f, o, budget, ring_sweeps);
            }
            return done_with(s);
          },
          "h_min"_a, "h_max"_a, "slope"_a, "points"_a, "boxes"_a, "balls"_a, "hysteresis"_a, "min_edge_fraction"_a, "refine"_a, "coarsen"_a,
          "max_operations"_a, "max_microseconds"_a, "ring_sweeps"_a.none())
      .def("validate", [](const PyMultires& p) { p.multires.validate(); }, nb::call_guard<python::ReleaseGil>())
      // (reads: the GIL released while waiting for the mutex, which a refinement thread may hold long)
      .def_prop_ro("n_vertices", [](const PyMultires& p) { return read(p, [](const LiveMesh& l) { return l.n_vertices(); }); })
      .def_prop_ro("n_tets", [](const PyMultires& p) { return read(p, [](const LiveMesh& l) { return l.n_tets(); }); })
      .def_prop_ro("volume", [](const PyMultires& p) { return read(p, [](const LiveMesh& l) { return l.volume(); }); })
      .def_prop_ro("min_edge_length", [](const PyMultires& p) { return read(p, [](const LiveMesh& l) { return l.options().min_edge_length; }); })
      .def("non_reference_vertices", [](const PyMultires& p) {
        return adopt(read(p, [](const LiveMesh& l) { return l.non_reference_vertices(); }));
      })
      .def("is_reference", [](const PyMultires& p, std::uint64_t id) {
        return read(p, [&](const LiveMesh& l) { return l.is_reference(id); });
      })
      .def("has_vertex", [](const PyMultires& p, std::uint64_t id) {
        return read(p, [&](const LiveMesh& l) { return l.has_vertex(id); });
      })
      .def("vertices", [](const PyMultires& p) { return adopt(read(p, [](const LiveMesh& l) { return l.vertices(); })); })
      // (an unknown id: std::out_of_range, which nanobind raises as IndexError)
      .def("neighbours", [](const PyMultires& p, std::uint64_t id) {
        return adopt(read(p, [&](const LiveMesh& l) { return l.neighbours(id); }));
      })
      .def("position", [](const PyMultires& p, std::uint64_t id) {
        return read(p, [&](const LiveMesh& l) { return l.position(id); });
      })
      .def("shortest_edge", [](const PyMultires& p, std::uint64_t id) {
        return read(p, [&](const LiveMesh& l) { return l.shortest_edge(id); });
      })
      .def("longest_edge", [](const PyMultires& p, std::uint64_t id) {
        return read(p, [&](const LiveMesh& l) { return l.longest_edge(id); });
      })
      .def("boundary", [](const PyMultires& p) {
        const std::vector<BoundaryFace> faces = read(p, [](const LiveMesh& l) { return l.boundary(); });
        std::vector<std::uint64_t> ids, v;
        for (const BoundaryFace& f : faces) {
          ids.push_back(f.id);
          v.insert(v.end(), f.vertices.begin(), f.vertices.end());
        }
        return nb::make_tuple(adopt(std::move(ids), {faces.size()}), adopt(std::move(v), {faces.size(), 3}));
      })
      .def("vertex_slots", [](const PyMultires& p, const Ids& ids) {
        const Model& model = p.multires.model();
        std::vector<long> slots(ids.size(), -1);
        {
          python::ReleaseGil release;
          std::shared_lock guard(model.lock);
          const auto& map = model.incidence.vertex_slot;
          if (model.incidence.built) {
            for (std::size_t i = 0; i < slots.size(); ++i) {
              const auto found = map.find(ids.data()[i]);
              if (found != map.end()) slots[i] = found->second;
            }
          } else {
            for (std::size_t i = 0; i < slots.size(); ++i)
              for (int v = 0; v < model.n_vertices(); ++v)
                if (model.vertex_ids[static_cast<std::size_t>(v)] == ids.data()[i]) slots[i] = v;
          }
        }
        const std::size_t n = slots.size();
        return adopt(std::move(slots), {n});
      })
      .def_prop_ro("counters", [](const PyMultires& p) {
        const LiveMesh::Counters c = read(p, [](const LiveMesh& l) { return l.counters(); });
        nb::dict d;
        d["inserted"] = c.inserted;
        d["split"] = c.split;
        d["removed"] = c.removed;
        d["outside"] = c.outside;
        d["duplicate"] = c.duplicate;
        d["too_close"] = c.too_close;
        d["boundary_conflict"] = c.boundary_conflict;
        d["flat"] = c.flat;
        d["removal_flat"] = c.removal_flat;
        d["reference"] = c.reference;
        d["unknown"] = c.unknown;
        d["removal_conflict"] = c.removal_conflict;
        return d;
      })
      .def_prop_rw(
          "recording",
          [](PyMultires& p) {
            python::ReleaseGil release;
            std::lock_guard g(p.record_mutex);
            return p.recording;
          },
          [](PyMultires& p, bool on) {
            python::ReleaseGil release;
            std::lock_guard g(p.record_mutex);
            p.recording = on;
          })
      .def("renumber",
           [](PyMultires& p) {
             ChangeMaps maps;
             {
               python::ReleaseGil release;
               maps = p.multires.renumber();
             }
             return maps_dict(maps);
           })
      .def("reserve",
           [](PyMultires& p, long vertices, long tets) {
             python::ReleaseGil release;
             p.multires.reserve(vertices, tets);
           },
           "vertices"_a, "tets"_a)
      // an Interaction on the live mesh's boundary that follows every later change: made and followed
      // under the Multiresolution's mutex, so that no change of a refining thread comes in between, and
      // kept alive by this object, with its model and state, from the moment it follows (a Ctrl-C
      // raised before the caller stored it freed a follower that the next change then wrote to)
      .def(
          "_interaction",
          [](PyMultires& p, nb::handle model_object, nb::handle state_object, const Tool& tool, const ContactOptions& options) {
            const Model& model = nb::cast<const Model&>(model_object);
            State& state = nb::cast<State&>(state_object);
            if (&model != &p.multires.model()) throw std::invalid_argument("the interaction's model is not the multiresolution's");
            // (one it does not carry would miss every change: each call after it raised, its change applied)
            std::vector<State*> carried;
            {
              python::ReleaseGil release;
              carried = p.multires.states();
            }
            if (std::find(carried.begin(), carried.end(), &state) == carried.end())
              throw std::invalid_argument(
                  "the interaction's state is not carried by the multiresolution: give it to Multiresolution(model, states) "
                  "or attach() it first");
            Interaction* made = read(p, [&](const LiveMesh& l) {
              auto i = std::make_unique<Interaction>(model, state, tool, l.boundary(), options);
              p.followers.push_back(i.get());
              return i.release();
            });
            nb::object out;
            try {
              out = nb::cast(made, nb::rv_policy::take_ownership);
            } catch (...) {
              read(p, [&](const LiveMesh&) { std::erase(p.followers, made); });
              delete made;
              throw;
            }
            p.kept.push_back(nb::make_tuple(out, model_object, state_object));  // (the GIL held, as for every change of kept)
            return out;
          },
          "model"_a, "state"_a, "tool"_a, "options"_a)
      .def("take_changes", [](PyMultires& p) {
        std::vector<PyMultires::Recorded> taken;
        {
          python::ReleaseGil release;
          std::lock_guard g(p.record_mutex);
          taken.swap(p.recorded);
        }
        nb::list out;
        for (const auto& r : taken) out.append(change_dict(r.change, r.maps));
        return out;
      });
}

}  // namespace viscera
