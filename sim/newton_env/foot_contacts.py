"""Foot-sphere contacts on the terrain heightfield in closed form, in place of Newton's per-triangle GJK / MPR.

Newton's ``CollisionPipeline`` collides every robot shape with every heightfield triangle prism its bounding box
overlaps by GJK / MPR (spheres included: heightfields keep the generic path), then reduces the contacts per shape
pair; with 5 cm cells the four foot spheres are 69-85 % of those triangle pairs and that kernel is 80 % of the
GPU's physics step (docs/PERFORMANCE.md). A sphere against a triangulated heightfield has an exact answer: the
closest point of each triangle of the cells within reach. ``FootHeightfieldContacts`` removes the foot-terrain
pairs from the pipeline's explicit pair list and writes those contacts itself, one thread per foot, straight into
the same ``newton.Contacts`` buffer (Newton's writer format, so MuJoCo-Warp's solver and the contact sensor read
them like the pipeline's), after the pipeline's pass.

Per triangle, with ``c`` the sphere centre, ``n`` the triangle's upward normal and ``s = n . (c - v0)``:

- ``s >= 0`` (centre above the triangle's plane): separation ``|c - q| - r`` along ``(c - q) / |c - q|``, ``q`` the
  triangle's closest point to ``c`` (a face, edge or vertex contact);
- ``s < 0`` and ``c`` right under the triangle (its projection on the plane inside it): the centre is inside the
  triangle's downward prism, separation ``s - r`` along ``n`` (Newton's one-sided prisms do the same);
- otherwise no contact from this triangle (a neighbour's plane is the one above the centre).

Of the candidates within the pair's detection gap (the sum of both shapes' gaps, as in Newton), each foot keeps the
closest (face, edge or vertex: the closest point of the whole surface) and then up to ``MAX_CONTACTS_PER_FOOT - 1``
face contacts whose normals differ from every kept one by more than ``acos(NORMAL_MERGE_COS)``: a foot in the
corner of a step gets the tread and the riser, a foot on flat ground one contact (the edge points of the
neighbouring triangles are no local minimum of the distance to the surface; Newton's per-triangle contacts keep
them and its reduction thins them out).
"""

from __future__ import annotations

import numpy as np
import warp as wp

import newton

MAX_CONTACTS_PER_FOOT = wp.constant(3)
NORMAL_MERGE_COS = wp.constant(0.95)  # kept contacts' normals differ by > 18 deg
_NO_CONTACT = wp.constant(1.0e9)


@wp.func
def closest_point_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
    """Closest point to ``p`` of triangle ``abc`` (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


@wp.func
def sphere_triangle_contact(c: wp.vec3, radius: float, a: wp.vec3, b: wp.vec3, d: wp.vec3):
    """(separation m, unit normal terrain -> sphere, terrain point, face) of a sphere and one heightfield triangle
    prism; ``face`` 1 where the terrain point lies inside the triangle (normal = the triangle's), 0 on an edge or a
    vertex; separation ``_NO_CONTACT`` where the triangle gives none (see the module docstring)."""
    n = wp.normalize(wp.cross(b - a, d - a))
    s = wp.dot(c - a, n)
    q = closest_point_on_triangle(c, a, b, d)
    proj = c - s * n  # projection of the centre on the triangle's plane
    face = int(0)
    if wp.length(q - proj) < 1.0e-6:
        face = 1
    if s >= 0.0:
        v = c - q
        dist = wp.length(v)
        if face == 1 or dist < 1.0e-9:
            return s - radius, n, proj, 1
        return dist - radius, v / dist, q, 0
    if face == 1:
        return s - radius, n, proj, 1
    return _NO_CONTACT, n, q, 0


@wp.func
def heightfield_vertex(elevation: wp.array[wp.float32], offset: int, ncol: int, row: int, col: int,
                       hx: float, hy: float, dx: float, dy: float, min_z: float, z_range: float) -> wp.vec3:
    """Grid vertex (row along y, col along x) in the heightfield's frame, Newton's layout and elevation scaling."""
    z = min_z + elevation[offset + row * ncol + col] * z_range
    return wp.vec3(-hx + float(col) * dx, -hy + float(row) * dy, z)


@wp.kernel(enable_backward=False)
def foot_heightfield_contacts_kernel(
    body_q: wp.array[wp.transform],
    shape_body: wp.array[int],
    shape_transform: wp.array[wp.transform],
    shape_scale: wp.array[wp.vec3],
    shape_gap: wp.array[float],
    shape_margin: wp.array[float],
    foot_shapes: wp.array[int],
    terrain_shape: int,
    terrain_xform: wp.transform,
    elevation: wp.array[wp.float32],
    offset: int,
    nrow: int,
    ncol: int,
    hx: float,
    hy: float,
    min_z: float,
    max_z: float,
    contact_max: int,
    # newton.Contacts, appended to
    contact_count: wp.array[int],
    out_shape0: wp.array[int],
    out_shape1: wp.array[int],
    out_point0: wp.array[wp.vec3],
    out_point1: wp.array[wp.vec3],
    out_offset0: wp.array[wp.vec3],
    out_offset1: wp.array[wp.vec3],
    out_normal: wp.array[wp.vec3],
    out_margin0: wp.array[float],
    out_margin1: wp.array[float],
    out_tids: wp.array[int],
):
    """One thread per foot sphere (``foot_shapes``, global shape ids): its contacts with the heightfield shape."""
    i = wp.tid()
    shape = foot_shapes[i]
    body = shape_body[shape]
    X_wb = body_q[body]
    X_ws = wp.transform_multiply(X_wb, shape_transform[shape])
    X_tw = wp.transform_inverse(terrain_xform)
    c = wp.transform_point(X_tw, wp.transform_get_translation(X_ws))  # centre in the heightfield's frame
    radius = shape_scale[shape][0]
    margin_t = shape_margin[terrain_shape]
    margin_f = shape_margin[shape]
    gap = shape_gap[terrain_shape] + shape_gap[shape]
    reach = radius + margin_t + margin_f + gap

    dx = 2.0 * hx / float(ncol - 1)
    dy = 2.0 * hy / float(nrow - 1)
    z_range = max_z - min_z
    col0 = wp.max(int(wp.floor((c[0] - reach + hx) / dx)), 0)
    col1 = wp.min(int(wp.floor((c[0] + reach + hx) / dx)), ncol - 2)
    row0 = wp.max(int(wp.floor((c[1] - reach + hy) / dy)), 0)
    row1 = wp.min(int(wp.floor((c[1] + reach + hy) / dy)), nrow - 2)
    if col0 > col1 or row0 > row1 or c[2] - reach > max_z:
        return

    X_bw = wp.transform_inverse(X_wb)
    centre_body = wp.transform_get_translation(shape_transform[shape])
    kept0 = wp.vec3(0.0)
    kept1 = wp.vec3(0.0)
    for k in range(MAX_CONTACTS_PER_FOOT):
        best = float(_NO_CONTACT)
        best_n = wp.vec3(0.0, 0.0, 1.0)
        best_q = wp.vec3(0.0)
        for row in range(row0, row1 + 1):
            for col in range(col0, col1 + 1):
                p00 = heightfield_vertex(elevation, offset, ncol, row, col, hx, hy, dx, dy, min_z, z_range)
                p10 = heightfield_vertex(elevation, offset, ncol, row, col + 1, hx, hy, dx, dy, min_z, z_range)
                p01 = heightfield_vertex(elevation, offset, ncol, row + 1, col, hx, hy, dx, dy, min_z, z_range)
                p11 = heightfield_vertex(elevation, offset, ncol, row + 1, col + 1, hx, hy, dx, dy, min_z, z_range)
                for t in range(2):
                    p2 = p11
                    p3 = p01
                    if t == 0:
                        p2 = p10
                        p3 = p11
                    sep, nrm, q, face = sphere_triangle_contact(c, radius, p00, p2, p3)
                    sep = sep - margin_t - margin_f
                    ok = sep < gap and sep < best
                    if k > 0 and face == 0:  # beyond the closest: face contacts only (an edge point of a
                        ok = False  # neighbour on flat ground is no contact of its own)
                    if k > 0 and wp.dot(nrm, kept0) > NORMAL_MERGE_COS:
                        ok = False
                    if k > 1 and wp.dot(nrm, kept1) > NORMAL_MERGE_COS:
                        ok = False
                    if ok:
                        best = sep
                        best_n = nrm
                        best_q = q
        if best >= _NO_CONTACT:
            return
        if k == 0:
            kept0 = best_n
        else:
            kept1 = best_n
        n_w = wp.transform_vector(terrain_xform, best_n)
        idx = wp.atomic_add(contact_count, 0, 1)
        if idx < contact_max:
            # Newton's writer format (newton/_src/sim/collide.py::write_contact): point0 on the terrain (world frame,
            # body -1), point1 the sphere centre in the foot's body frame, offsets = (radius + margin) x normal.
            out_shape0[idx] = terrain_shape
            out_shape1[idx] = shape
            out_point0[idx] = wp.transform_point(terrain_xform, best_q)
            out_point1[idx] = centre_body
            out_offset0[idx] = margin_t * n_w
            out_offset1[idx] = wp.transform_vector(X_bw, -(radius + margin_f) * n_w)
            out_normal[idx] = n_w
            out_margin0[idx] = margin_t
            out_margin1[idx] = radius + margin_f
            out_tids[idx] = 0


class FootHeightfieldContacts:
    """Closed-form foot-sphere / heightfield contacts for ``model`` (see the module docstring).

    Args:
        model: the finalized model: one static heightfield shape (body -1) and sphere feet.
        foot_shapes: global shape ids of every world's foot spheres, ``(num_envs * 4,)``.
    """

    def __init__(self, model: newton.Model, foot_shapes: np.ndarray):
        types = model.shape_type.numpy()
        bodies = model.shape_body.numpy()
        terrain = np.flatnonzero(types == int(newton.GeoType.HFIELD))
        if terrain.size != 1 or bodies[terrain[0]] != -1:
            raise ValueError(f"FootHeightfieldContacts needs exactly one static heightfield shape; the model has "
                             f"{terrain.size} heightfield shapes (bodies {bodies[terrain].tolist()})")
        foot_shapes = np.asarray(foot_shapes, dtype=np.int32).ravel()
        not_spheres = foot_shapes[types[foot_shapes] != int(newton.GeoType.SPHERE)]
        if not_spheres.size:
            raise ValueError(f"FootHeightfieldContacts: foot shapes {not_spheres[:8].tolist()} are not spheres")
        self.terrain_shape = int(terrain[0])
        self.foot_shapes = foot_shapes
        hfd = model.heightfield_data.numpy()[int(model.shape_heightfield_index.numpy()[self.terrain_shape])]
        self._hfield = (int(hfd["data_offset"]), int(hfd["nrow"]), int(hfd["ncol"]), float(hfd["hx"]),
                        float(hfd["hy"]), float(hfd["min_z"]), float(hfd["max_z"]))
        self._terrain_xform = wp.transform(*model.shape_transform.numpy()[self.terrain_shape])
        self._foot_shapes = wp.array(foot_shapes, dtype=int, device=model.device)
        self.model = model

    def pipeline_shape_pairs(self) -> wp.array:
        """The model's explicit shape pairs without the foot-terrain pairs, for ``CollisionPipeline(
        shape_pairs_filtered=...)``."""
        pairs = self.model.shape_contact_pairs.numpy()
        feet = np.zeros(self.model.shape_count, dtype=bool)
        feet[self.foot_shapes] = True
        t = self.terrain_shape
        foot_terrain = ((pairs[:, 0] == t) & feet[pairs[:, 1]]) | ((pairs[:, 1] == t) & feet[pairs[:, 0]])
        if foot_terrain.sum() != self.foot_shapes.size:
            raise ValueError(f"FootHeightfieldContacts: the model's contact pairs hold {int(foot_terrain.sum())} "
                             f"foot-terrain pairs, expected one per foot ({self.foot_shapes.size})")
        return wp.array(pairs[~foot_terrain], dtype=wp.vec2i, device=self.model.device)

    def launch(self, state: newton.State, contacts: newton.Contacts) -> None:
        """Append the feet's contacts to ``contacts`` (after the pipeline's pass at the same ``state``)."""
        m = self.model
        wp.launch(
            foot_heightfield_contacts_kernel,
            dim=self.foot_shapes.size,
            inputs=[state.body_q, m.shape_body, m.shape_transform, m.shape_scale, m.shape_gap, m.shape_margin,
                    self._foot_shapes, self.terrain_shape, self._terrain_xform, m.heightfield_elevations,
                    *self._hfield, contacts.rigid_contact_max],
            outputs=[contacts.rigid_contact_count, contacts.rigid_contact_shape0, contacts.rigid_contact_shape1,
                     contacts.rigid_contact_point0, contacts.rigid_contact_point1, contacts.rigid_contact_offset0,
                     contacts.rigid_contact_offset1, contacts.rigid_contact_normal, contacts.rigid_contact_margin0,
                     contacts.rigid_contact_margin1, contacts.rigid_contact_tids],
            device=m.device,
        )
