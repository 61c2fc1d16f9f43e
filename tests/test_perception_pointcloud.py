"""Click-ray picking on a point cloud (the studio's contact clicks)."""

from __future__ import annotations

import numpy as np

from afford_studio.perception.pointcloud import ray_pick


def _two_walls():
    # two parallel 20x20 cm walls of points, at x = 1.0 (front) and x = 1.3 (behind), 5 mm spacing
    g = np.arange(-0.1, 0.1001, 0.005)
    yy, zz = np.meshgrid(g, g)
    wall = np.stack([np.zeros(yy.size), yy.ravel(), zz.ravel()], axis=1)
    return np.concatenate([wall + [1.0, 0, 0], wall + [1.3, 0, 0]])


def test_ray_pick_hits_the_front_surface_nearest_the_ray():
    pts = _two_walls()
    i = ray_pick(pts, origin=[0, 0, 0], direction=[1.0, 0.031, -0.052])
    assert i is not None
    hit = pts[i]
    assert abs(hit[0] - 1.0) < 1e-9  # the front wall, not the one behind it
    assert np.linalg.norm(hit[1:] - [0.031, -0.052]) < 0.005  # within the grid spacing of where the ray lands


def test_ray_pick_misses_return_none_and_behind_is_ignored():
    pts = _two_walls()
    assert ray_pick(pts, origin=[0, 0, 0], direction=[1.0, 0.5, 0.0]) is None  # passes beside both walls
    assert ray_pick(pts, origin=[0, 0, 0], direction=[-1.0, 0.0, 0.0]) is None  # the cloud is behind the camera
