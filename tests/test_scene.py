"""Boxes and the report's workbench (Table 1.2)."""

from __future__ import annotations

import numpy as np
import pytest

import qpmp


def test_workbench_is_table_1_2_stacked_on_z0() -> None:
    bottom, middle, top = qpmp.workbench((0.0, 0.5, 0.0))
    np.testing.assert_array_equal(bottom.size, [0.35, 0.35, 0.3])
    np.testing.assert_array_equal(middle.size, [0.3, 0.3, 0.1])
    np.testing.assert_array_equal(top.size, [0.2, 0.2, 0.1])
    assert bottom.lower[2] == 0.0
    assert middle.lower[2] == pytest.approx(bottom.upper[2])
    assert top.lower[2] == pytest.approx(middle.upper[2])
    assert top.upper[2] == pytest.approx(0.5)
    for box in (bottom, middle, top):
        np.testing.assert_array_equal(box.center[:2], [0.0, 0.5])


@pytest.mark.parametrize(
    ("center", "size", "field"),
    [
        ((0, 0, 0), (0.1, 0.0, 0.1), "size"),
        ((0, 0, 0), (0.1, -1.0, 0.1), "size"),
        ((0, 0, np.nan), (0.1, 0.1, 0.1), "center"),
        ((0, 0, 0), (0.1, np.inf, 0.1), "size"),
        ((0, 0), (0.1, 0.1, 0.1), "center"),
        ("abc", (0.1, 0.1, 0.1), "center"),
    ],
)
def test_bad_boxes_are_obstacle_errors(center: object, size: object, field: str) -> None:
    with pytest.raises(qpmp.ObstacleError, match=field) as info:
        qpmp.Box(center, size)  # type: ignore[arg-type]
    assert isinstance(info.value, ValueError)


def test_box_is_immutable_and_compares_by_value() -> None:
    a = qpmp.Box((0, 0, 0), (1, 2, 3), name="a")
    assert a == qpmp.Box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0], name="a")
    with pytest.raises(ValueError):
        a.center[0] = 1.0
    assert a.contains((0.5, 1.0, 1.5)) and not a.contains((0.6, 0, 0))


def test_scene_model_adds_every_obstacle(elbow: qpmp.Robot) -> None:
    boxes = qpmp.workbench()
    model, ids = qpmp.scene_model(elbow, boxes)
    assert len(ids) == 3
    for box, gid in zip(boxes, ids, strict=True):
        np.testing.assert_allclose(model.geom_size[gid], box.half)
        np.testing.assert_allclose(model.geom_pos[gid], box.center)
    assert model.nq == elbow.n


def test_carried_on_one_segment_agrees_with_the_elementwise_answer() -> None:
    """``carried_on`` (one segment, a Python bool) reads what ``carried`` reads for every segment:
    held after the pick waypoint up to and including the place waypoint."""
    product = qpmp.Product(1, 3)
    segments = np.arange(6)
    np.testing.assert_array_equal([product.carried_on(int(k)) for k in segments], product.carried(segments))
    assert [product.carried_on(k) for k in range(6)] == [False, False, True, True, False, False]
    assert all(type(product.carried_on(k)) is bool for k in range(6))
