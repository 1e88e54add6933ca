# SPDX-License-Identifier: GPL-3.0-or-later
"""Tools, trajectories, box-triangle queries and the split step of a tissue and a tool, from Python."""

import numpy as np
import pytest

import viscera as vs


def block(n=4):
    mesh = vs.box(n)
    model = vs.make_model(mesh, fixed=lambda x: x[:, 2] < 1e-9)
    return model, vs.State(model)


def poke_and_lift():
    """The probe 6 mm into the block's top over 30 ms, held 20 ms, lifted away by 60 ms."""
    top = [0.0612, 0.0587]
    return vs.Trajectory([0.0, 0.03, 0.05, 0.06], [vs.Pose(top + [0.101]), vs.Pose(top + [0.094]),
                                                   vs.Pose(top + [0.094]), vs.Pose(top + [0.14])])


def probed_live_block(**refinement):
    """box3's model and state, made live, a probe's interaction following it and its ToolRefinement
    (h_min 8 mm; `refinement`: its other options)."""
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    interaction = vs.Interaction(model, state, vs.make_probe(), multires=mr)
    return model, state, mr, interaction, vs.ToolRefinement(mr, 0.008, **refinement)


def press(depth=0.008, seconds=0.1):
    above = vs.Pose([0.0612, 0.0587, 0.101])
    under = vs.Pose([0.0612, 0.0587, 0.1 - depth])
    return vs.Trajectory([0.0, seconds], [above, under])


def test_a_probe_is_two_boxes_whose_tip_ends_at_the_origin():
    probe = vs.make_probe()
    probe.validate()
    assert probe.box_names == ("shaft", "tip")
    tip = probe.world_box(1)
    assert tip.centre[2] - tip.half_extents[2] == pytest.approx(0.0, abs=1e-15)
    probe.pose = vs.Pose([0, 0, 1.0])
    assert probe.world_box(1).contains([0, 0, 1.001])


def test_bad_tools_and_keyframes_raise_value_errors_that_name_the_problem():
    with pytest.raises(ValueError, match="no box"):
        vs.Tool().validate()
    with pytest.raises(ValueError, match="must be finite and > 0"):
        vs.make_probe(shaft_length=-1.0)
    with pytest.raises(ValueError, match="increase strictly"):
        vs.Trajectory([0.0, 0.0], [vs.Pose(), vs.Pose()])
    with pytest.raises(ValueError, match="one pose per time"):
        vs.Trajectory([0.0, 1.0], [vs.Pose()])
    model, state = block(2)
    interaction = vs.Interaction(model, state, vs.make_probe())
    with pytest.raises(ValueError, match="unit quaternion"):
        interaction.set_pose(vs.Pose([0, 0, 0], [2, 0, 0, 0]))
    with pytest.raises(ValueError, match="not finite"):
        interaction.set_pose(vs.Pose([np.nan, 0, 0]))
    for bad in (-0.001, np.nan, np.inf):
        with pytest.raises(ValueError, match="rounding must be finite and >= 0"):
            vs.Interaction(model, state, vs.make_probe(), rounding=bad)
    with pytest.raises(ValueError, match="iterations must be >= 1"):
        vs.Interaction(model, state, vs.make_probe(), iterations=0)
    with pytest.raises(ValueError, match="exceeds the smallest half extent of box 'shaft'"):
        vs.Interaction(model, state, vs.make_probe(), rounding=0.01)


def test_a_trajectory_interpolates_and_its_velocity_is_the_derivative():
    path = press(0.01, 0.1)
    assert path.at(0.05).position == pytest.approx([0.0612, 0.0587, 0.0955])
    assert path.velocity(0.05).linear == pytest.approx([0, 0, -0.11])
    assert path.at(1.0).position == pytest.approx([0.0612, 0.0587, 0.09])


def test_overlap_and_intersection_points():
    box = vs.Obb([0, 0, 0], np.eye(3), [1, 1, 1])
    a, b, c = np.array([-5.0, -5, 0]), np.array([5.0, -5, 0]), np.array([0.0, 5, 0])
    assert vs.overlaps(box, a, b, c)
    assert not vs.overlaps(box, a + [0, 0, 1.5], b + [0, 0, 1.5], c + [0, 0, 1.5])
    points = vs.intersection_points(box, a, b, c)
    assert points.shape == (4, 3)  # the four vertical edges cross the triangle
    assert np.abs(points[:, 2]).max() < 1e-12
    assert vs.distance(box, [3.0, 0, 0]) == pytest.approx(2.0)
    tool = vs.make_probe()  # distance(tool, p), as in C++: to the nearest of its boxes
    tool.pose = vs.Pose([0.0, 0.0, 0.0])
    far = [0.5, 0.0, 0.0]
    assert vs.distance(tool, far) == pytest.approx(min(vs.distance(tool.world_box(i), far) for i in range(len(tool.boxes))))
    assert vs.tool_distance(tool, far) == vs.distance(tool, far)


def test_the_free_queries_refuse_a_point_not_finite_and_a_box_validate_refuses():
    # (a triangle with a NaN corner overlapped the box with two intersection points; the distance to a
    # NaN point was nan from a box and inf from a tool; boxes Obb.validate refuses gave distances)
    nan = float("nan")
    box = vs.Obb([0, 0, 0], np.eye(3), [1, 1, 1])
    corners = ([0.0, 0, 0], [0.0, 1, 0], [0.0, 0, 1])
    for k in range(3):
        bad = [list(c) for c in corners]
        bad[k][0] = nan
        for query in (vs.overlaps, vs.intersection_points):
            with pytest.raises(ValueError, match=f"{'abc'[k]} is not finite"):
                query(box, *bad)
    for target in (box, vs.make_probe()):
        with pytest.raises(ValueError, match="point is not finite"):
            vs.distance(target, [nan, 0, 0])
    for bad, fault in ((vs.Obb([0, 0, 0], 2 * np.eye(3), [1, 1, 1]), "orthonormal"),
                       (vs.Obb([0, 0, 0], np.eye(3), [-1, 1, 1]), "half extent <= 0")):
        for call in (lambda: vs.distance(bad, [2, 0, 0]), lambda: vs.overlaps(bad, *corners),
                     lambda: vs.intersection_points(bad, *corners)):
            with pytest.raises(ValueError, match=fault):
                call()


def test_pressing_a_block_pushes_the_tool_back_and_no_vertex_gets_inside():
    model, state = block(4)
    interaction = vs.Interaction(model, state, vs.make_probe())
    opts = vs.StepOptions(dt="auto")
    path = press()
    for _ in range(300):
        interaction.set_pose(path.at(state.time), path.velocity(state.time))
        interaction.collide()
        interaction.relax(opts)
    tip = interaction.tool.world_box(1)
    positions = np.array(state.positions)
    local = (positions - tip.centre) @ tip.axes
    inside = np.all(np.abs(local) < tip.half_extents - 1e-12, axis=1)
    assert not inside.any()
    assert interaction.force[2] > 0
    assert interaction.contact["faces"] > 0
    # touching after the response (to rounding); half a millimetre deeper, the surfaces cross
    interaction.set_pose(vs.Pose(path.at(state.time).position - [0, 0, 5e-4]))
    found = interaction.collide()
    assert len(found["points"]) > 0 and found["points"].shape[1] == 3


def test_an_interaction_follows_a_live_mesh():
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    interaction = vs.Interaction(model, state, vs.make_probe(), multires=mr)
    faces = interaction.n_faces
    interaction.set_pose(vs.Pose([0.0612, 0.0587, 0.0995]))
    found = interaction.collide()
    assert len(found["points"]) > 0
    stats = mr.refine_region(found["points"][0], 0.02, 0.01)
    assert stats["inserted"] + stats["split"] > 0
    assert interaction.n_faces > faces
    interaction.relax(vs.StepOptions(dt="auto"))
    assert interaction.force[2] >= 0
    # the faces found by their persistent ids and vertex slots, after the change (deeper: the response
    # left the surface touching the tool)
    interaction.set_pose(vs.Pose([0.0612, 0.0587, 0.099]))
    found = interaction.collide()
    assert len(found["faces"]) > 0
    ids, vertex_ids = mr.boundary()
    by_id = {int(i): sorted(v) for i, v in zip(ids, vertex_ids.tolist())}
    slot_ids = np.asarray(model.vertex_ids)
    assert found["face_ids"].shape == found["faces"].shape and found["face_vertices"].shape == (len(found["faces"]), 3)
    for face_id, slots in zip(found["face_ids"], found["face_vertices"]):
        assert by_id[int(face_id)] == sorted(slot_ids[slots].tolist())


def test_a_tools_boxes_are_a_tuple_set_as_a_whole():
    # (a list was a fresh copy at every read: tool.boxes.append(b) was lost in silence)
    tool = vs.make_probe()
    with pytest.raises(AttributeError):
        tool.boxes.append(tool.boxes[0])
    tool.boxes = list(tool.boxes) + [vs.Obb([0, 0, 0.2], np.eye(3), [0.001, 0.001, 0.001])]
    tool.box_names = list(tool.box_names) + ["cap"]
    assert len(tool.boxes) == 3 and tool.box_names[-1] == "cap"
    tool.validate()


def test_tool_refinement_and_the_contact_loop_from_python():
    model, state, mr, interaction, refinement = probed_live_block()
    path = poke_and_lift()
    start = model.n_vertices
    record = vs.run_contact_loop(interaction, path, 0.1, refinement=refinement, max_operations=40)
    n = len(record["time"])
    assert n > 100 and record["force"].shape == (n, 3)
    assert record["vertices"].max() > start and record["vertices"][-1] == start  # refined, then coarsened back
    assert record["force"][:, 2].max() > 0
    assert np.all(record["relaxation_us"] > 0) and np.all(record["dt"] > 0)
    # of each iteration's refinement, the model's lock held exclusively: some, never more than all of it
    assert np.all(record["locked_us"] <= record["refinement_us"]) and record["locked_us"].max() > 0
    assert len(refinement.inserted) == 0
    mr.validate()
    with pytest.raises(ValueError, match="h_min"):
        vs.ToolRefinement(mr, 0.0)
    with pytest.raises(ValueError, match="ring_sweeps"):
        vs.ToolRefinement(mr, 0.008, ring_sweeps=-1)
    with pytest.raises(ValueError, match="max_operations"):
        vs.run_contact_loop(interaction, path, 0.2, max_operations=-3)


def test_a_tool_refinements_inserted_points_are_those_still_in_the_mesh():
    # (a point its own release had removed was listed until the next update)
    model, state, mr, interaction, refinement = probed_live_block()
    path = poke_and_lift()
    released = listed = 0
    while state.time < 0.1:
        interaction.set_pose(path.at(state.time), path.velocity(state.time))
        interaction.collide()
        done = refinement.update(interaction, max_operations=40)
        released += done["released"]["removed"]
        inserted = refinement.inserted
        listed = max(listed, len(inserted))
        assert all(mr.has_vertex(int(v)) for v in inserted)
        interaction.relax(vs.StepOptions(dt="auto"))
    assert released > 0 and listed > 0 and len(refinement.inserted) == 0


def test_an_interaction_on_a_state_the_multiresolution_does_not_carry_is_refused():
    # (it was made, then every change raised once applied, and nothing undid it)
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    other = vs.State(model)
    with pytest.raises(ValueError, match="state is not carried by the multiresolution"):
        vs.Interaction(model, other, vs.make_probe(), multires=mr)
    assert mr.insert([[0.031, 0.047, 0.052]])["inserted"] == 1
    vs.reset(model, other)
    mr.attach(other)
    vs.Interaction(model, other, vs.make_probe(), multires=mr)
    assert mr.insert([[0.061, 0.047, 0.052]])["inserted"] == 1
    mr.validate()


def test_a_tool_refinement_without_coarsening_keeps_what_it_refined():
    # the sizing field's passes (C++ ToolRefinementOptions::adapt) from Python: coarsen=False leaves the
    # contact's refinement behind the tool; the release of its points goes on
    def run(**adapt):
        model, state, mr, interaction, refinement = probed_live_block(adapt_interval=4, **adapt)
        path = poke_and_lift()
        record = vs.run_contact_loop(interaction, path, 0.1, refinement=refinement, max_operations=40)
        mr.validate()
        return model.n_vertices, record["vertices"].max()
    start = block(3)[0].n_vertices
    end, most = run()
    kept_end, kept_most = run(coarsen=False)
    assert end == start and most > start and kept_end > start
    model, state = block(2)
    mr = vs.Multiresolution(model, [state])
    for fraction in (float("nan"), -1.0, 2.0):
        with pytest.raises(ValueError, match="min_edge_fraction must be in"):
            vs.ToolRefinement(mr, 0.05, min_edge_fraction=fraction)


def test_the_tool_property_is_a_copy():
    # it was a reference into the interaction: written there, it skipped every check and raced the
    # contact (a segfault with a thread changing its boxes beside one colliding)
    model = vs.make_model(vs.box(2), fixed=lambda x: x[:, 2] < 1e-9)
    contact = vs.Interaction(model, vs.State(model), vs.make_probe())
    tool = contact.tool
    tool.boxes = []
    assert len(contact.tool.boxes) == 2



def test_the_surface_tree_follows_positions_set_by_hand():
    # the tree follows the engine's moves; positions set by the setter, reset, copy_state or
    # solve_static bump the state's position writes and are refitted; in-place writes need refit()
    model, state = block(4)
    interaction = vs.Interaction(model, state, vs.make_probe())
    interaction.set_pose(vs.Pose([0.05, 0.05, 0.13]))  # 3 cm above the top: nothing touches
    for _ in range(3):
        interaction.relax(vs.StepOptions())
    assert len(interaction.collide()["faces"]) == 0
    lifted = np.array(state.positions)
    lifted[:, 2] += 0.035  # the top 5 mm into the 10 mm tip
    state.positions = lifted
    found = interaction.collide()
    assert len(found["faces"]) > 0  # (0 before: the tree still held the old positions)
    # each point names the entry of faces (and face_box) it lies on
    assert len(found["point_entry"]) == len(found["points"]) > 0
    assert all(0 <= entry < len(found["faces"]) for entry in found["point_entry"])
    vs.reset(model, state)
    assert len(interaction.collide()["faces"]) == 0
    other = vs.State(model)
    other.positions = lifted
    vs.copy_state(model, other, state)
    assert len(interaction.collide()["faces"]) > 0
    vs.reset(model, state)
    assert len(interaction.collide()["faces"]) == 0
    state.positions[:, 2] += 0.035  # in place, through the view: not seen
    assert len(interaction.collide()["faces"]) == 0
    interaction.refit()
    assert len(interaction.collide()["faces"]) > 0


def test_contact_options_are_keywords_and_an_interaction_reads_and_sets_them():
    options = vs.ContactOptions(iterations=3, max_face_depth=0.25, refit_fraction=0.1)
    assert (options.faces, options.iterations, options.max_face_depth, options.refit_fraction, options.rounding) == (
        True, 3, 0.25, 0.1, 0.0)
    model, state = block(2)
    interaction = vs.Interaction(model, state, vs.make_probe(), max_face_depth=0.3, refit_fraction=0.5)
    assert (interaction.options.max_face_depth, interaction.options.refit_fraction) == (0.3, 0.5)
    interaction.set_options(options)
    assert interaction.options.iterations == 3
    with pytest.raises(ValueError, match="max_face_depth must be finite and > 0"):
        interaction.set_options(vs.ContactOptions(max_face_depth=0.0))
    with pytest.raises(ValueError, match="refit_fraction must be finite and >= 0"):
        vs.Interaction(model, state, vs.make_probe(), refit_fraction=np.nan)
    assert interaction.options.iterations == 3  # (a refused set changes nothing)


def test_indices_and_times_out_of_range_raise_errors_that_name_them():
    box = vs.make_probe().world_box(0)
    for k in (-1, 8):
        with pytest.raises(IndexError, match=f"corner {k}: a box has corners 0 to 7"):
            box.corner(k)
    with pytest.raises(IndexError, match="box 5: the tool has boxes 0 to 1"):
        vs.make_probe().world_box(5)
    path = press()
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="the time is not finite"):
            path.at(bad)
        with pytest.raises(ValueError, match="the time is not finite"):
            path.velocity(bad)
