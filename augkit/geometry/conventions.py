r"""Conventions of augkit, written once. Every other module follows these; each has a
``test_convention_*`` test in ``tests/geometry/test_conventions.py``.

Camera frame
------------
The *rectified camera frame* of KITTI (camera 0 after ``R0_rect``): x right, y down, z
forward, metres. ``P2`` (3 x 4) projects it into the left colour image: ``P2 = K [I | t2]``
with ``t2 = K^-1 P2[:, 3]`` (camera 2 sits about 6 cm left of camera 0). The *depth* a pixel
sees is the third row of ``P2 @ [X, 1]`` (``z + t2_z``, 2.7 mm from ``z`` for KITTI).
Pixel centres are at integer coordinates (``u = 0`` is the centre of the first column).

Velodyne frame: x forward, y left, z up. ``X_rect = R0_rect @ (Tr_velo_to_cam @ [X_velo, 1])``.

Boxes (KITTI labels)
--------------------
A label box is ``(x, y, z, h, w, l, ry)``: ``(x, y, z)`` is the centre of the *bottom face*
in the rectified camera frame; ``h, w, l`` are height, width, length in metres (the label
file stores them in that order, ``h w l``); ``ry`` (``rotation_y``) is the rotation about
+y (down) in ``[-pi, pi]``. In the *object frame* the car's length runs along +x (forward,
its heading), height along -y (up is -y, the box spans ``y in [-h, 0]``), width along +z
(+z is the car's left). ``X_cam = R_y(ry) @ X_obj + (x, y, z)`` with::

    R_y(ry) = [[ cos ry, 0, sin ry],
               [      0, 1,      0],
               [-sin ry, 0, cos ry]]

so the heading is ``(cos ry, 0, -sin ry)``: ``ry = 0`` faces camera-right (+x),
``ry = -pi/2`` faces away from the camera (+z), ``ry = +pi/2`` faces the camera.

Corner order (:func:`augkit.geometry.box_to_corners`), object frame, x forward::

            4 ----------- 5          top    (y = -h)
           /|            /|
          7 ----------- 6 |
          | |           | |
          | 0 ----------|-1          bottom (y = 0)
          |/            |/
          3 ----------- 2
        rear           front --> +x (heading)

    corner:   0      1      2      3      4      5      6      7
    x      : +l/2   +l/2   -l/2   -l/2   +l/2   +l/2   -l/2   -l/2
    y      :  0      0      0      0     -h     -h     -h     -h
    z      : +w/2   -w/2   -w/2   +w/2   +w/2   -w/2   -w/2   +w/2

0-1-5-4 is the front face (``BOX_FACES`` lists faces counter-clockwise seen from outside); 0-3-7-4 the left side
(+z); corners ``i`` and ``i + 4`` share
``x, z``. This is the order of the KITTI devkit and most KITTI tools.

Rotations
---------
Quaternions are Hamilton, scalar first: ``q = (w, x, y, z)``, unit norm, acting as
``v' = q v q^-1``; ``q`` and ``-q`` are the same rotation (functions return ``w >= 0``).

Egocentric vs allocentric: the egocentric rotation is the object's rotation in the camera
frame; the allocentric one is relative to the viewing ray through the object's centre.
Yaw form (KITTI's ``alpha``): ``alpha = ry - atan2(x, z)``, wrapped to ``[-pi, pi)``.
Full 6-DoF form: ``R_ego = R_ray @ R_allo`` where ``R_ray`` is the smallest rotation taking
the optical axis ``(0, 0, 1)`` onto the unit ray ``t / |t|``. For an object on the
horizontal plane through the camera (``y = 0``) the two agree; elsewhere the yaw form is
KITTI's definition and the full form is what ROI-10D regresses for 6-DoF.

Lifting (ROI-10D, eq. 1)
------------------------
``B_i = q (+-w/2, +-h/2, +-l/2) q^-1 + K^-1 (x z, y z, z)``: the paper's object frame has
width along x, height along y (down) and length along z, with the origin at the box
*centre*; ``(x, y)`` is the projected 3D centre in pixels and ``z`` its depth. A KITTI box
with yaw ``ry`` has the paper rotation ``q = quat(R_y(ry + pi/2))`` (the paper frame is the
KITTI object frame turned by -90 deg about y, so ``q = 1`` is a car seen from behind).
"""

import numpy as np

#: Sign table of the 8 corners in the object frame: x (length), y (height, 0 bottom / -1 top), z (width).
CORNER_SIGNS = np.array(
    [
        [+1, 0, +1],
        [+1, 0, -1],
        [-1, 0, -1],
        [-1, 0, +1],
        [+1, -1, +1],
        [+1, -1, -1],
        [-1, -1, -1],
        [-1, -1, +1],
    ],
    dtype=np.float64,
)

#: The 12 box edges as corner index pairs (bottom ring, top ring, pillars).
BOX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])

#: The 6 faces as corner index quadruples, outward-facing when seen from outside (CCW).
BOX_FACES = np.array([[0, 4, 5, 1], [2, 6, 7, 3], [3, 7, 4, 0], [1, 5, 6, 2], [4, 7, 6, 5], [3, 0, 1, 2]])
