"""Every unmeasured mm² of M has one reason (core.feedback.records.unmeasured_status): on the table,
no admissible view, out of the arm's reach, or the loop stopped first; in report.json too.
Planned at 160 x 128 with no feedback iteration, to keep the file to seconds."""

import numpy as np
import pytest
import trimesh

from core import settings
from core.feedback import loop as loop_module
from core.feedback.loop import FeedbackLoop
from core.feedback.records import REASONS, STATUSES, unmeasured_status
from core.model.part import load_part
from core.planning.coverage import resting_faces
from core.cli.report import loop_report
from core.model.samples import load_sample
from tests.plans import planned
from core.settings import Settings

TINY = settings.parse_assignments(["tc.resolution_px=160x128", "loop.max_iter=0"])


@pytest.fixture(scope="module")
def step_block():
    """The step block after V0's scan alone: the switch K closed at k_max = 0 with holes left."""
    return planned("step_block", TINY, 1)


def reason_areas(loop, status):
    return {name: loop.surf.weight[status == STATUSES.index(name)].sum() for name in REASONS}


def test_status_takes_the_first_reason_that_holds():
    # columns: table, no view, out of reach, loop stopped, measured, measured on the table
    expected = np.array([0, 1, 1, 1, 1, 0], bool)
    sensor = np.array([0, 0, 1, 1, 1, 0], bool)
    reach = np.array([0, 0, 0, 1, 1, 0], bool)
    covered = np.array([0, 0, 0, 0, 1, 1], bool)
    status = unmeasured_status(expected, sensor, reach, covered)
    assert status.dtype == np.int8
    assert [STATUSES[s] for s in status] == ["on_table", "no_view", "out_of_reach",
                                             "loop_stopped", "measured", "measured"]
    assert (unmeasured_status(expected, sensor, reach) != 0).all()  # nothing scanned yet
    with pytest.raises(ValueError, match="one per surface sample"):
        unmeasured_status(expected, sensor[:3], reach)


def test_every_unmeasured_sample_has_one_reason_and_their_areas_sum(step_block):
    loop = step_block
    status = loop.unmeasured
    assert status.shape == (len(loop.surf.points),) and set(np.unique(status)) <= {0, 1, 2, 3, 4}
    assert np.array_equal(status == 0, loop.evaluation.covered)  # measured: what Λ found
    unmeasured = loop.surf.weight.sum() - loop.surf.weight[loop.evaluation.covered].sum()
    areas = loop.unmeasured_areas_mm2()
    assert sum(areas.values()) == pytest.approx(unmeasured, rel=1e-6)
    assert areas == pytest.approx(reason_areas(loop, status), rel=1e-9)
    block = loop.unmeasured_block
    assert block["area_mm2"] == pytest.approx(unmeasured, abs=1e-3)
    assert sum(r["area_mm2"] for r in block["reasons"].values()) == pytest.approx(
        block["area_mm2"], abs=4 * 5e-4)
    assert block["share"] == pytest.approx(unmeasured / loop.surf.mesh.area, abs=1e-6)
    # out of reach is the report's unreachable surface, sample for sample
    assert np.array_equal(status == STATUSES.index("out_of_reach"), loop.unreachable)
    assert block["reasons"]["out_of_reach"]["area_mm2"] == loop.unreachable_block["area_mm2"]


def test_on_table_is_the_area_of_the_faces_resting_on_it(step_block):
    loop = step_block
    mesh = loop.surf.mesh
    resting = mesh.area_faces[resting_faces(mesh, loop.surf.fixture_z)].sum()
    assert resting > 0.2 * mesh.area  # the block's underside
    assert loop.unmeasured_areas_mm2()["on_table"] == pytest.approx(resting, rel=0.05)


def test_out_of_reach_does_not_hinge_on_how_many_cones_a_round_aims(step_block, monkeypatch):
    # every sample called out of reach has had a cone aimed near it: with 6 anchors a round
    # instead of 120 the rounds go on until none is untried, and find what 120 find (in one
    # round of 6 the step block's measurable share fell 0.0086: what no cone was aimed near
    # counted as out of reach)
    monkeypatch.setattr(loop_module, "ANCHORS", 6)
    again = FeedbackLoop(*load_sample("step_block"), step_block.chosen, 1)  # its setup, kept
    _, measurable = again._measurable()  # computed afresh, the kept setup left as it is
    area = step_block.surf.weight[step_block.surf.expected].sum()
    out = step_block.sensor_measurable & step_block.surf.expected
    assert (out & ~step_block.measurable).sum() > 100  # the step block has an out of reach
    lost = step_block.surf.weight[out & step_block.measurable & ~measurable].sum() / area
    assert lost < 0.002 and len(again.witnesses) >= 4


def test_loop_stopped_at_k_max_zero_is_the_hole_area_left(step_block):
    loop = step_block
    assert loop.stop == {"reason": "max_iterations", "k": 0}
    left = loop.unmeasured_areas_mm2()["loop_stopped"]
    assert left > 0.05 * loop.surf.expected_area_mm2  # V0 alone leaves feedback work
    # the measurable surface no scan covered: Λ's holes, computed by Λ itself
    assert left == pytest.approx(loop.evaluation.hole_area_mm2, rel=1e-6)
    block = loop.unmeasured_block
    assert block["stop"] == "max_iterations"
    assert "max iterations at k=0" in block["reasons"]["loop_stopped"]["meaning"]


def test_before_the_first_scan_all_but_the_table_waits_on_the_loop(step_block):
    part, world = load_sample("step_block")
    # f0 and its measurable surface kept
    loop = FeedbackLoop(part, world, Settings.of(TINY), seed=1)
    status = loop.unmeasured
    assert loop.evaluation is None and not (status == 0).any()
    areas = loop.unmeasured_areas_mm2()
    surf = loop.surf
    assert areas["on_table"] == pytest.approx(surf.weight[~surf.expected].sum(), rel=1e-9)
    assert areas["loop_stopped"] == pytest.approx(surf.weight[loop.measurable].sum(), rel=1e-9)
    assert loop.unmeasured_block["stop"] is None
    assert np.array_equal(loop.unmeasured_at(0), status)  # k = 0 not yet evaluated


def test_report_carries_the_areas_and_the_summary_says_them(step_block):
    loop = step_block
    lines = []
    report = loop_report(loop, None, progress=lines.append)
    surf = loop.surf
    assert report["expected_area_mm2"] == pytest.approx(surf.expected_area_mm2, abs=1e-3)
    assert report["surface_area_mm2"] == pytest.approx(surf.mesh.area, abs=1e-3)
    # coverage is a share of the expected area
    measured = surf.weight[loop.evaluation.covered & surf.expected].sum()
    assert report["coverage"] * report["expected_area_mm2"] == pytest.approx(measured, rel=1e-5)
    assert report["unmeasured"] == loop.unmeasured_block
    assert set(report["unmeasured"]["reasons"]) == set(REASONS)
    (line,) = [t for t in lines if t.startswith("  unmeasured ")]
    areas = report["unmeasured"]["reasons"]
    assert f"on the table {areas['on_table']['area_mm2']:,.0f}" in line
    assert f"loop stopped {areas['loop_stopped']['area_mm2']:,.0f}" in line


def slotted_blocks():
    """Two 100 x 200 x 60 mm blocks 3 mm apart on the table: a slot 60 mm deep, open at
    its ends."""
    halves = [trimesh.creation.box((100.0, 200.0, 60.0)).apply_translation([x, 0, 30.0])
              for x in (448.5, 551.5)]
    mesh = trimesh.util.concatenate(halves)
    return load_part(mesh.export(file_type="stl"), file_type="stl", name="slot")


def test_a_narrow_slots_walls_have_no_view_and_a_sensor_only_study_no_reach():
    values = {**TINY, **settings.parse_assignments(["loop.require_reach=false"])}
    loop = FeedbackLoop(slotted_blocks(), None, Settings.of(values))
    loop.run()
    surf, status = loop.surf, loop.unmeasured
    walls = (np.abs(surf.points[:, 0] - 500.0) < 1.6) & (np.abs(surf.normals[:, 0]) > 0.9)
    deep = walls & (surf.points[:, 2] < 50.0) & (np.abs(surf.points[:, 1]) < 80.0)
    no_view = status == STATUSES.index("no_view")
    # 3 mm wide and 10 mm down, a wall is seen only past θ2; from its open ends only near them
    assert no_view[deep].mean() > 0.98
    assert not (no_view & ~walls).any()  # the outside of the blocks is in view
    assert loop.unmeasured_areas_mm2()["out_of_reach"] == 0.0
