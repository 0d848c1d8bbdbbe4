"""LabelledWindow: bytes round trip, sweep sharing, version checks; ground estimate on slopes; pieces fusion."""

from __future__ import annotations

import io
import json
import warnings

import numpy as np
import pytest

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import se3
from selfsup_motion_ros.labels.config import GroundConfig, MaskConfig, PiecesConfig
from selfsup_motion_ros.labels.ground import (_interpolate, _neighbour_median, classify_ground, ground_cells,
                                              ground_mask)
from selfsup_motion_ros.labels.mask import DYNAMIC, IGNORE, STATIC, CameraEvidence, combine_mask, object_vote
from selfsup_motion_ros.labels.pieces import NO_PIECE, CameraSegments, fuse_pieces
from selfsup_motion_ros.labels.window import LabelledWindow


def make_window(rng: np.random.Generator) -> LabelledWindow:
    sweeps = [np.c_[rng.uniform(-30, 30, (n, 3)), rng.uniform(0, 255, n)].astype(np.float32)
              for n in (500, 400, 450, 300)]
    masks = [rng.choice([STATIC, DYNAMIC, IGNORE], len(s)).astype(np.int8) for s in sweeps[:3]]
    poses = np.stack([se3(translation=[k, 0, 0]) for k in range(3)])
    return LabelledWindow(
        stamp_ns=1_000_000_000, frame_offsets=np.array([0.0, -0.5, 0.5]),
        frame_stamps_ns=np.array([1_000_000_000, 500_000_000, 1_500_000_000]),
        frame_points=sweeps[:3], frame_masks=masks, pieces=rng.integers(-1, 20, 500).astype(np.int32),
        frame_poses=poses, input_offsets=np.array([-1.0, -0.5, 0.0]),
        input_stamps_ns=np.array([0, 500_000_000, 1_000_000_000]),
        input_points=[sweeps[3], sweeps[1], sweeps[0]], input_poses=poses[[1, 1, 0]])


@pytest.mark.parametrize("compress", [False, True])
def test_window_round_trip(compress):
    window = make_window(np.random.default_rng(0))
    data = window.to_bytes(compress=compress)
    back = LabelledWindow.from_bytes(data)
    assert back.stamp_ns == window.stamp_ns
    for name in ("frame_offsets", "frame_stamps_ns", "frame_poses", "input_offsets", "input_stamps_ns",
                 "input_poses", "pieces"):
        assert np.array_equal(getattr(back, name), getattr(window, name)), name
    for a, b in zip(window.frame_points + window.input_points, back.frame_points + back.input_points):
        assert np.allclose(a[:, :3], b[:, :3], atol=0.005 + 1e-6)
        assert np.allclose(a[:, 3], b[:, 3], rtol=1e-3, atol=0.1)
    for a, b in zip(window.frame_masks, back.frame_masks):
        assert np.array_equal(a, b)
    assert np.array_equal(back.static_points(0)[:, :3], back.frame_points[0][window.frame_masks[0] == STATIC, :3])
    # 4 distinct sweeps of 1650 points stored once each, ~8 bytes per point
    assert len(data) < 1650 * 8 + 8000


def test_window_keeps_intensities_beyond_float16():
    window = make_window(np.random.default_rng(1))
    for points in window.frame_points + window.input_points:
        points[:, 3] = 65535.0 + np.arange(len(points), dtype=np.float32) % 7  # raw 16-bit return strengths
    back = LabelledWindow.from_bytes(window.to_bytes())
    for a, b in zip(window.frame_points + window.input_points, back.frame_points + back.input_points):
        np.testing.assert_array_equal(a[:, 3], b[:, 3])


def test_window_rejects_other_bytes_and_versions():
    with pytest.raises(ValueError, match="not a labelled window"):
        LabelledWindow.from_bytes(b"not an archive")
    data = make_window(np.random.default_rng(1)).to_bytes()
    arrays = dict(np.load(io.BytesIO(data)))
    header = json.loads(arrays["header"].tobytes())
    arrays["header"] = np.frombuffer(json.dumps({**header, "version": 9}).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    with pytest.raises(ValueError, match="version 9"):
        LabelledWindow.from_bytes(buf.getvalue())


def test_window_checks_shapes_and_range():
    window = make_window(np.random.default_rng(2))
    with pytest.raises(ValueError, match="pieces"):
        LabelledWindow(**{**window.__dict__, "pieces": np.zeros(3, np.int32)})
    window.frame_points[0][0, 0] = 500.0
    with pytest.raises(ValueError, match="500.0 m"):
        window.to_bytes()


def test_window_from_steps_puts_the_current_sweep_first():
    pts = np.array([[1.0, 2.0, 0.5], [3.0, 4.0, 0.0]], np.float32)
    moving = np.array([True, False])
    window = LabelledWindow.from_steps({-1: (pts - 1, moving), 0: (pts, moving), 2: (pts + 1, ~moving)},
                                       pieces=np.array([0, -1]), frame_interval_s=0.5, stamp_ns=10,
                                       input_points=[pts, pts])
    assert window.frame_offsets.tolist() == [0.0, -0.5, 1.0]
    assert window.frame_stamps_ns.tolist() == [10, 10 - 500_000_000, 10 + 1_000_000_000]
    assert window.frame_points[1].shape == (2, 4) and window.frame_points[1][0].tolist() == [0.0, 1.0, -0.5, 0.0]
    assert window.frame_masks[2].tolist() == [STATIC, DYNAMIC]
    assert window.input_offsets.tolist() == [-0.5, 0.0] and window.input_stamps_ns.tolist() == [10 - 500_000_000, 10]
    with pytest.raises(ValueError, match="needs frame 0"):
        LabelledWindow.from_steps({1: (pts, moving)}, pieces=np.array([0, -1]))


def test_ground_follows_slope_and_ignores_car_roof():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-20, 20, (8000, 2))
    z = 0.1 * xy[:, 0] + rng.normal(0, 0.02, len(xy))  # 10 % slope: 4 m of height change
    car_xy = rng.uniform([4, 4], [8.5, 6], (600, 2))
    car_z = 0.1 * car_xy[:, 0] + rng.uniform(0.35, 1.6, len(car_xy))
    points = np.r_[np.c_[xy, z], np.c_[car_xy, car_z]]
    ground = ground_mask(points, config=GroundConfig())
    assert ground[:8000].mean() > 0.97
    assert ground[8000:].mean() < 0.05
    flat_cut = points[:, 2] < 0.3  # a fixed z cut fails on the slope
    assert flat_cut[:8000].mean() < 0.6


def test_neighbour_median_and_interpolation_hand_cases_and_nan_rules():
    grid = np.array([[1.0, 2.0, np.nan], [4.0, np.nan, 6.0]])
    # cell (0, 0): neighbours 2, 4 (the others NaN or outside) -> 3; (1, 1): 1, 2, 4, 6 -> 3; (0, 2): 2, 6 -> 4
    assert np.allclose(_neighbour_median(grid), [[3.0, 4.0, 4.0], [1.5, 3.0, 2.0]])
    assert _neighbour_median(np.array([[np.nan, 1.0]]))[0, 0] == 1.0
    assert np.isnan(_neighbour_median(np.array([[5.0]])))[0, 0]
    rng = np.random.default_rng(6)
    heights = rng.normal(size=(17, 23))
    heights[rng.random(heights.shape) < 0.4] = np.nan
    padded = np.pad(heights, 1, constant_values=np.nan)
    stack = np.stack([padded[1 + r:18 + r, 1 + c:24 + c] for r in (-1, 0, 1) for c in (-1, 0, 1) if (r, c) != (0, 0)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
        reference = np.nanmedian(stack, axis=0)
    assert np.allclose(_neighbour_median(heights), reference, equal_nan=True)
    # Bilinear between (0, 0) = 1 and (0, 1) = 2; the NaN corners (0, 2) and (1, 1) carry no weight.
    assert np.allclose(_interpolate(grid, np.array([0.25, 1.5, 0.0]), np.array([0.0, 0.0, 0.5])), [1.25, 2.0, 2.5])
    assert np.isnan(_interpolate(np.full((2, 2), np.nan), np.array([0.5]), np.array([0.5])))[0]


def test_object_base_is_not_ground_but_stays_out_of_pieces():
    rng = np.random.default_rng(4)
    xy = rng.uniform(-10, 10, (4000, 2))
    floor = np.c_[xy, rng.normal(0, 0.02, len(xy))]
    # a car standing on the ground: its side face from 0 to 1.5 m at x = 5
    side = np.c_[np.full(300, 5.0), rng.uniform(-2, 2, 300), rng.uniform(0.0, 1.5, 300)]
    points = np.r_[floor, side]
    ground, low = classify_ground(points, config=GroundConfig())
    base = (np.arange(len(points)) >= 4000) & (points[:, 2] < 0.1)
    assert base.sum() > 10
    assert not ground[base].any() and low[base].all()
    far_floor = (np.arange(len(points)) < 4000) & (np.abs(points[:, 0] - 5.0) > 0.5)
    assert ground[far_floor].mean() > 0.99
    assert np.array_equal(classify_ground(points, config=GroundConfig(object_height=0.0))[0], low)


def test_ground_cells_by_share_of_ground_points():
    rng = np.random.default_rng(5)
    floor = np.c_[rng.uniform(-10, 10, (4000, 2)), rng.normal(0, 0.02, 4000)]
    pole = np.array([[0.5, 0.5, 1.0], [0.5, 0.5, 1.5]])        # two high points in cell 1
    points = np.r_[floor, pole]
    # Three cells: 0 the floor left of x = 0, 1 the floor right of it with the pole, 2 nothing.
    cells = np.where(points[:, 0] < 0, 0, 1)
    ground = ground_mask(points, config=GroundConfig())
    right = cells == 1
    share_right = ground[right].mean()                          # all but the pole's two points
    assert 0.99 < share_right < 1.0
    assert ground_cells(points, cells, 3, share=1.0, config=GroundConfig()).tolist() == [True, False, False]
    assert ground_cells(points, cells, 3, share=share_right, config=GroundConfig()).tolist() == [True, True, False]
    with pytest.raises(ValueError, match="share"):
        ground_cells(points, cells, 3, share=0.0, config=GroundConfig())
    with pytest.raises(ValueError, match="cells"):
        ground_cells(points, cells[:-1], 3, share=1.0, config=GroundConfig())


def test_combine_mask_policies():
    points = np.array([[5.0, 0.0, 0.5], [1.0, 5.0, 0.5], [5.0, 0.1, 0.5], [5.0, 0.0, 0.0]])
    visible = np.array([True, True, False, True])
    dynamic = np.array([True, False, False, False])
    ev = CameraEvidence("cam", projection=type("P", (), {"visible": visible})(), f2d=np.zeros((4, 2)),
                        f3d=np.zeros((4, 3)), dynamic=dynamic)
    ground = np.array([False, False, False, True])
    grid = GridConfig()
    assert combine_mask(points, [ev], ground, config=MaskConfig(), grid=grid).tolist() == [1, 0, -1, 0]
    assert combine_mask(points, [ev], ground, config=MaskConfig(unseen="dynamic"), grid=grid).tolist() == [1, 0, 1, 0]
    # the original code's cone along the driving axis (|x| > 4 |y| in base_link) is forced dynamic
    coned = combine_mask(points, [ev], ground, config=MaskConfig(unseen="static", cone_ratio=4.0), grid=grid)
    assert coned.tolist() == [1, 0, 1, 0]


def test_cameras_that_disagree_leave_a_point_unlabelled():
    # Point 0: one camera says dynamic, the other static; point 1: both dynamic; point 2: both static.
    points = np.array([[5.0, 0.0, 0.5], [6.0, 0.0, 0.5], [7.0, 0.0, 0.5]])

    def camera(dynamic):
        return CameraEvidence("cam", projection=type("P", (), {"visible": np.ones(3, bool)})(), f2d=np.zeros((3, 2)),
                              f3d=np.zeros((3, 3)), dynamic=np.array(dynamic))

    cameras = [camera([True, True, False]), camera([False, True, False])]
    ground = np.zeros(3, bool)
    assert combine_mask(points, cameras, ground, config=MaskConfig(), grid=GridConfig()).tolist() == [-1, 1, 0]
    anyone = combine_mask(points, cameras, ground, config=MaskConfig(disagreement="dynamic"), grid=GridConfig())
    assert anyone.tolist() == [1, 1, 0]


def test_pillar_vote():
    # 4 points in one pillar, 3 static: the pillar is static (> 60 %); 2 of 2 dynamic in another stay dynamic
    points = np.array([[1.01, 1.01, 0.5]] * 4 + [[5.01, 5.01, 0.5]] * 2)
    dynamic = np.array([True, False, False, False, True, True])
    ev = CameraEvidence("cam", projection=type("P", (), {"visible": np.ones(6, bool)})(), f2d=np.zeros((6, 2)),
                        f3d=np.zeros((6, 3)), dynamic=dynamic)
    mask = combine_mask(points, [ev], np.zeros(6, bool), config=MaskConfig(pillar_vote=True), grid=GridConfig())
    assert mask.tolist() == [0, 0, 0, 0, 1, 1]


def test_object_vote_hand_computed():
    # Cluster A: 10 points along x in contiguous 0.25 m cells, 7 dynamic, 2 static, 1 unlabelled -> 7 of 9 >= 0.7:
    # all dynamic, the unlabelled one too. Cluster B, 5 m away: 2 of 4 dynamic -> all static. Cluster C: 2 labelled
    # points and 1 unlabelled, too few voters -> unchanged. A ground point inside A keeps its label.
    a = np.c_[np.arange(10) * 0.2, np.zeros(10)]
    b = np.c_[np.full(4, 5.0), np.arange(4) * 0.1]
    c = np.c_[np.full(3, -5.0), np.arange(3) * 0.1]
    ground_point = np.array([[0.3, 0.05]])
    points = np.r_[a, b, c, ground_point]
    mask = np.array([1, 1, 1, 1, 0, 1, 1, 0, 1, -1] + [1, 0, 1, 0] + [1, 0, -1] + [0], dtype=np.int8)
    movable = np.r_[np.ones(17, bool), False]
    out = object_vote(points, mask, movable, share=0.7, cell=0.25)
    assert out.tolist() == [1] * 10 + [0] * 4 + [1, 0, -1] + [0]
    assert out.dtype == np.int8 and mask[4] == 0  # the input is not changed
    # 7 of 9 is under a share of 0.8: cluster A becomes static, its unlabelled point too
    assert object_vote(points, mask, movable, share=0.8, cell=0.25)[:10].tolist() == [0] * 10


def test_object_vote_connects_diagonal_cells_only_when_adjacent():
    # (0.1, 0.1) and (0.35, 0.35) share a cell corner (8-connected); (0.85, 0.85) is two cells away
    points = np.array([[0.1, 0.1], [0.35, 0.35], [0.1, 0.12], [0.85, 0.85], [0.9, 0.9], [0.86, 0.9]])
    mask = np.array([1, 1, 0, 0, 0, 1], dtype=np.int8)
    out = object_vote(points, mask, np.ones(6, bool), share=0.5, cell=0.25)
    assert out.tolist() == [1, 1, 1, 0, 0, 0]


def test_object_vote_ignores_a_cluster_two_cameras_disagree_on():
    # Three clusters of 12 points, 5 m apart. Camera 1 judges all 36; camera 2 the first 10 of A and 9 of B, all
    # static but one of A. A: camera 1 calls it dynamic (10 of 12 >= 0.7), camera 2 static (1 of 10 < 0.3), each
    # over MIN_CAMERA_VOTERS -> IGNORE, all of it. B: camera 2 judged only 9 (< 10) -> its points' vote, 10 of 12
    # dynamic. C: camera 1 says 6 of 12 (neither) -> its points' vote, 6 of 12: static.
    line = np.arange(12) * 0.2
    points = np.r_[np.c_[line, np.zeros(12)], np.c_[line, np.full(12, 5.0)], np.c_[line, np.full(12, -5.0)]]
    says_1 = np.r_[[True] * 10 + [False] * 2, [True] * 10 + [False] * 2, [True] * 6 + [False] * 6]
    seen_2 = np.r_[[True] * 10 + [False] * 2, [True] * 9 + [False] * 3, [False] * 12]
    says_2 = np.zeros(36, bool)
    says_2[0] = True
    mask = np.where(says_1, DYNAMIC, STATIC).astype(np.int8)
    movable = np.ones(36, bool)
    cameras = [(np.ones(36, bool), says_1), (seen_2, says_2)]
    out = object_vote(points, mask, movable, share=0.7, cell=0.25, cameras=cameras)
    assert out.tolist() == [IGNORE] * 12 + [DYNAMIC] * 12 + [STATIC] * 12
    assert object_vote(points, mask, movable, share=0.7, cell=0.25)[:12].tolist() == [DYNAMIC] * 12
    # at a share of 0.5 no camera disagrees with itself: one camera at 6 of 12 dynamic, alone, is no conflict
    alone = [(np.ones(36, bool), says_1)]
    assert IGNORE not in object_vote(points, mask, movable, share=0.5, cell=0.25, cameras=alone).tolist()
    assert IGNORE not in object_vote(points, mask, movable, share=0.3, cell=0.25, cameras=alone).tolist()
    with pytest.raises(ValueError, match=r"\(35,\)"):
        object_vote(points, mask, movable, share=0.7, cell=0.25, cameras=[(np.ones(35, bool), says_1[:35])])
    # through combine_mask: two cameras' evidence, the switch on and off
    evidence = [CameraEvidence(f"cam{k}", projection=type("P", (), {"visible": seen})(), f2d=np.zeros((36, 2)),
                               f3d=np.zeros((36, 3)), dynamic=says & seen)
                for k, (seen, says) in enumerate(cameras)]
    ground = np.zeros(36, bool)
    points_3d = np.c_[points, np.full(36, 0.8)]
    ignored = combine_mask(points_3d, evidence, ground, config=MaskConfig(), grid=GridConfig())  # the default
    voted = combine_mask(points_3d, evidence, ground, config=MaskConfig(object_conflict="vote"), grid=GridConfig())
    # voted: A's points both cameras judge differ (IGNORE each), its other 3 vote it static
    assert ignored[:12].tolist() == [IGNORE] * 12 and voted[:12].tolist() == [STATIC] * 12
    assert ignored[12:].tolist() == voted[12:].tolist()
    with pytest.raises(ValueError, match="object_conflict"):
        load_config(overrides={"labels": {"mask": {"object_conflict": "dynamic"}}})


def test_object_vote_in_combine_mask_and_bad_input():
    points = np.array([[10.0 + 0.1 * i, 2.0, 0.8] for i in range(4)])
    ev = CameraEvidence("cam", projection=type("P", (), {"visible": np.ones(4, bool)})(), f2d=np.zeros((4, 2)),
                        f3d=np.zeros((4, 3)), dynamic=np.array([True, True, True, False]))
    ground = np.zeros(4, bool)
    assert combine_mask(points, [ev], ground, config=MaskConfig(), grid=GridConfig()).tolist() == [1, 1, 1, 1]
    per_point = combine_mask(points, [ev], ground, config=MaskConfig(object_vote=0.0), grid=GridConfig())
    assert per_point.tolist() == [1, 1, 1, 0]
    with pytest.raises(ValueError, match="1.5"):
        MaskConfig(object_vote=1.5)
    with pytest.raises(ValueError, match="object_cell"):
        MaskConfig(object_cell=0.0)
    with pytest.raises(ValueError, match="share must be in"):
        object_vote(points, np.zeros(4, np.int8), np.ones(4, bool), share=0.0, cell=0.25)
    with pytest.raises(ValueError, match="-1"):
        object_vote(points, np.zeros(4, np.int8), np.ones(4, bool), share=0.5, cell=-1.0)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        object_vote(points, np.zeros(3, np.int8), np.ones(4, bool), share=0.5, cell=0.25)
    assert object_vote(points, np.zeros(4, np.int8), np.zeros(4, bool), share=0.5, cell=0.25).tolist() == [0] * 4


def _segments(labels_per_point: np.ndarray, n_points: int, seen: np.ndarray) -> CameraSegments:
    """A fake camera whose segment image is one row, point i at column i with label labels_per_point[i]."""
    seg = labels_per_point.astype(np.int32)[None, :]
    uv = np.c_[np.arange(n_points, dtype=float), np.zeros(n_points)]
    uv[~seen] = np.nan
    return CameraSegments(segments=seg, uv=uv, visible=seen, image_size=(n_points, 1))


def test_fuse_pieces_occlusion_cells_and_pruning():
    # object A: 8 dynamic points at x ~ 10 (two segments sharing BEV cells -> merged);
    # one point of A's first segment is 5 m behind (occluded, dropped); object B: 6 static points (pruned);
    # object C: 3 dynamic points (too few, pruned)
    a = np.array([[10.0 + 0.05 * i, 2.0 + 0.05 * (i % 4), 0.8] for i in range(8)])
    occluded = np.array([[15.0, 2.0, 0.8]])
    b = np.array([[20.0 + 0.1 * i, -3.0, 1.0] for i in range(6)])
    c = np.array([[-8.0, 5.0 + 0.1 * i, 0.6] for i in range(3)])
    points = np.r_[a, occluded, b, c]
    n = len(points)
    seg = np.r_[[0, 0, 0, 0, 1, 1, 1, 1], [0], [2] * 6, [3] * 3]
    mask = np.r_[[DYNAMIC] * 9, [STATIC] * 6, [DYNAMIC] * 3].astype(np.int8)
    cam = _segments(seg, n, np.ones(n, bool))
    pieces = fuse_pieces(points, mask, np.zeros(n, bool), [cam], lidar_origin=np.zeros(3),
                         config=PiecesConfig(), grid=GridConfig())
    assert len(set(pieces[:8])) == 1 and pieces[0] != NO_PIECE
    assert pieces[8] == NO_PIECE
    assert np.all(pieces[9:] == NO_PIECE)
    # ground points never join a piece
    ground = np.zeros(n, bool)
    ground[:8] = True
    assert np.all(fuse_pieces(points, mask, ground, [cam], lidar_origin=np.zeros(3), config=PiecesConfig(),
                              grid=GridConfig()) == NO_PIECE)


def test_fuse_pieces_across_cameras():
    # two cameras see the same 10 dynamic points, split into different segments: overlapping pieces merge
    points = np.array([[10.0 + 0.3 * i, 0.0, 0.8] for i in range(10)])
    mask = np.full(10, DYNAMIC, np.int8)
    cam0 = _segments(np.array([0] * 5 + [1] * 5), 10, np.ones(10, bool))
    cam1 = _segments(np.array([0] * 3 + [1] * 7), 10, np.ones(10, bool))
    pieces = fuse_pieces(points, mask, np.zeros(10, bool), [cam0, cam1], lidar_origin=np.zeros(3),
                         config=PiecesConfig(), grid=GridConfig())
    assert len(set(pieces.tolist())) == 1 and pieces[0] != NO_PIECE
