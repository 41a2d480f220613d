import numpy as np

from impostor_clouds.core.model import View
from impostor_clouds.core.sorting import back_to_front, view_depths


def _view(camera_to_world):
    return View(np.linalg.inv(camera_to_world), np.eye(4), 64, 64)


def test_depths_and_order_looking_down():
    # Camera at z = 10 looking down -Z (Blender's default camera frame, no rotation).
    camera = np.eye(4)
    camera[:3, 3] = [0.0, 0.0, 10.0]
    centers = np.array([[0.0, 0.0, 0.0], [3.0, -2.0, 5.0], [0.0, 0.0, -3.0], [1.0, 1.0, 12.0]])
    np.testing.assert_allclose(view_depths(centers, _view(camera)), [10.0, 5.0, 13.0, -2.0])
    assert back_to_front(centers, _view(camera)).tolist() == [2, 0, 1, 3]


def test_order_for_a_camera_looking_along_x_keeps_ties_stable():
    # Camera at the origin turned so its -Z axis points along world +X.
    camera = np.eye(4)
    camera[:3, :3] = [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]
    view = _view(camera)
    np.testing.assert_allclose(view.forward, [1.0, 0.0, 0.0], atol=1e-12)
    centers = np.array([[1.0, 0.0, 0.0], [4.0, 9.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, -7.0], [-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(view_depths(centers, view), [1.0, 4.0, 2.0, 4.0, -1.0])
    assert back_to_front(centers, view).tolist() == [1, 3, 2, 0, 4]
