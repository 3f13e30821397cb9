"""Unit tests of the SUMO conversions and statistics that need no SUMO."""

from __future__ import annotations

import numpy as np
import pytest

from prosim.errors import ProsimError
from prosim.scene import AgentType, SceneSource, SignalState, make_scene
from prosim.synth.generate import parse_kinds
from prosim.synth.mapconv import offset_polyline, signal_state_table
from prosim.synth.networks import NetworkKind
from prosim.synth.record import box_centre, heading_from_sumo, smooth_heading
from prosim.synth.stats import box_corners, corpus_stats, overlapping_steps


def test_heading_from_sumo_convention() -> None:
    # SUMO: degrees clockwise from north. Scene: radians counter-clockwise from +x.
    out = heading_from_sumo(np.array([0.0, 90.0, 180.0, 270.0, 45.0]))
    np.testing.assert_allclose(out, [np.pi / 2, 0.0, -np.pi / 2, np.pi, np.pi / 4], atol=1e-12)


def test_box_centre_is_behind_front_bumper() -> None:
    front = np.array([[10.0, 0.0], [0.0, 5.0]])
    heading = np.array([0.0, np.pi / 2])
    centre = box_centre(front, heading, np.array([4.0, 12.0]))
    np.testing.assert_allclose(centre, [[8.0, 0.0], [0.0, -1.0]], atol=1e-12)


def test_smooth_heading_handles_wrap_and_kinks() -> None:
    h = np.array([[3.10, -3.10, 3.12, -3.12, 3.13]])
    v = np.ones_like(h, bool)
    out = smooth_heading(h, v, 1)
    # averaging across the +-pi seam stays near pi, never near 0
    assert np.all(np.abs(np.abs(out) - np.pi) < 0.1)
    kink = np.concatenate([np.linspace(0.0, 1.0, 10), np.full(10, 1.4)])[None, :]
    sm = smooth_heading(kink, np.ones_like(kink, bool), 2)
    assert np.abs(np.diff(sm)).max() < np.abs(np.diff(kink)).max()
    # invalid steps are untouched, and do not pull valid neighbours
    v2 = np.ones_like(kink, bool)
    v2[0, 5] = False
    sm2 = smooth_heading(kink, v2, 2)
    assert sm2[0, 5] == kink[0, 5]


def test_signal_state_table_maps_sumo_characters() -> None:
    table = signal_state_table(np.array(["s", "l"]))
    assert table[0, ord("r")] == SignalState.STOP
    assert table[0, ord("y")] == SignalState.CAUTION
    assert table[0, ord("G")] == SignalState.GO
    assert table[0, ord("g")] == SignalState.GO
    assert table[1, ord("G")] == SignalState.ARROW_GO
    assert table[1, ord("r")] == SignalState.ARROW_STOP
    assert table[0, ord("O")] == SignalState.UNKNOWN
    assert table[0, ord("?")] == SignalState.UNKNOWN


def test_offset_polyline_goes_left() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    np.testing.assert_allclose(offset_polyline(line, 1.5), [[0.0, 1.5], [10.0, 1.5]])
    np.testing.assert_allclose(offset_polyline(line, -1.0), [[0.0, -1.0], [10.0, -1.0]])


def _two_car_scene(gap: float):
    t = 5
    pos = np.zeros((2, t, 2))
    pos[1, :, 0] = gap
    return make_scene(
        scenario_id="x",
        agent_ids=["a", "b"],
        agent_types=np.array([1, 1]),
        position=pos,
        heading=np.zeros((2, t)),
        velocity=np.zeros((2, t, 2)),
        size=np.array([[4.0, 2.0, 1.5], [4.0, 2.0, 1.5]]),
        valid=np.ones((2, t), bool),
        current_index=1,
        sdc_index=0,
        source=SceneSource("test", "mem"),
        frame_name="t",
    )


def test_overlap_counts_boxes_overlapping_more_than_half_a_square_metre() -> None:
    assert overlapping_steps(_two_car_scene(3.0)) == (10, 10)  # 1 m x 2 m = 2 m^2 overlap
    assert overlapping_steps(_two_car_scene(3.8)) == (10, 0)  # 0.2 m x 2 m = 0.4 m^2
    assert overlapping_steps(_two_car_scene(4.5)) == (10, 0)
    stats = corpus_stats([_two_car_scene(3.0), _two_car_scene(10.0)])
    assert stats.vehicle_steps == 20 and stats.overlap_steps == 10
    assert stats.overlap_rate == pytest.approx(0.5)


def test_box_corners_shape_and_extent() -> None:
    c = box_corners(np.array([[1.0, 2.0]]), np.array([np.pi / 2]), np.array([4.0]), np.array([2.0]))
    assert c.shape == (1, 4, 2)
    np.testing.assert_allclose(np.sort(c[0, :, 0]), [0, 0, 2, 2], atol=1e-12)
    np.testing.assert_allclose(np.sort(c[0, :, 1]), [0, 0, 4, 4], atol=1e-12)


def test_parse_kinds() -> None:
    assert parse_kinds(None) == tuple(NetworkKind)
    assert parse_kinds(["grid,merge", "tjunction"]) == (
        NetworkKind.GRID,
        NetworkKind.MERGE,
        NetworkKind.TJUNCTION,
    )
    with pytest.raises(ProsimError, match="unknown network kind 'roundabout'"):
        parse_kinds(["roundabout"])


def test_cli_rejects_missing_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    from prosim.cli import main

    assert main(["synth", "--out", "x"]) == 2
    assert "expected --n N and --out DIR" in capsys.readouterr().err
    assert main(["synth", "--n", "0", "--out", "x"]) == 2
    assert "--n must be >= 1" in capsys.readouterr().err


def test_agent_types_are_womd_values() -> None:
    assert int(AgentType.VEHICLE) == 1 and int(AgentType.PEDESTRIAN) == 2 and int(AgentType.CYCLIST) == 3


def test_importing_synth_does_not_import_sumo() -> None:
    import subprocess
    import sys

    code = (
        "import sys, prosim.synth, prosim.synth.stats, prosim.synth.embedded; "
        "print(any(m in sys.modules for m in ('libsumo', 'sumolib', 'sumo', 'traci')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_a_vehicle_stopped_dead_in_one_step_ends_its_track_there():
    from prosim.synth.record import end_at_impossible_stops

    dt = 0.1
    speed = np.array(
        [
            [9.0, 8.1, 7.2, 0.0, 0.0, 0.0],  # 72 m/s^2 in one step: SUMO's emergency stop
            [9.0, 8.1, 7.2, 6.3, 5.4, 4.5],  # 9 m/s^2: SUMO's emergency deceleration, kept
            [2.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # a pedestrian stopping: kept
            [9.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # absent when the speed "drops": kept
        ]
    )
    present = np.ones_like(speed, bool)
    present[3, 1] = False
    types = np.array([AgentType.VEHICLE, AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.VEHICLE], np.int8)
    out = end_at_impossible_stops(types, speed, present, dt)
    assert out[0].tolist() == [True, True, True, False, False, False]
    assert np.array_equal(out[1:], present[1:])
    assert end_at_impossible_stops(types, speed[1:2].repeat(4, 0), present, dt) is present
