"""Leg contacts on the terrain heightfield in closed form (foot spheres, shank capsules), in place of Newton's
per-triangle GJK / MPR.

Newton's ``CollisionPipeline`` collides every robot shape with every heightfield triangle prism its bounding box
overlaps by GJK / MPR (spheres included: heightfields keep the generic path), then reduces the contacts per shape
pair; with 5 cm cells the foot spheres and shank capsules were 98 % of those triangle pairs and that kernel 80 % of
the GPU's physics step (docs/PERFORMANCE.md). A sphere or a capsule against a triangulated heightfield has an exact
answer: the closest points of the triangles of the cells within reach. ``LegHeightfieldContacts`` removes those
shapes' terrain pairs from the pipeline's explicit pair list and writes their contacts itself, one thread per core
point kind (below) of each shape, straight into the same ``newton.Contacts`` buffer (Newton's writer format, so
MuJoCo-Warp's solver and the contact sensor read them like the pipeline's), after the pipeline's pass.

A contact is that of a sphere of the shape's radius centred at a point ``c`` of its core (a sphere's centre, a
point of a capsule's segment) with one triangle; with ``n`` the triangle's upward normal and ``s = n . (c - v0)``:

- ``s >= 0`` (``c`` above the triangle's plane): separation ``|c - q| - r`` along ``(c - q) / |c - q|``, ``q`` the
  triangle's closest point to ``c`` (a face, edge or vertex contact);
- ``s < 0`` and ``c`` right under the triangle (its projection on the plane inside it): ``c`` is inside the
  triangle's downward prism, separation ``s - r`` along ``n`` (Newton's one-sided prisms do the same);
- otherwise no contact from this triangle (a neighbour's plane is the one above ``c``).

A sphere has one core point. A capsule has three kinds: each end (the spheres a capsule lying on the ground stands
on) and, per triangle, the point of its segment closest to the triangle (a ridge under the capsule's middle), or
where the segment reaches below the triangle's plane inside its prism, its deepest point there. Of the
candidates within the pair's detection gap (the sum of both shapes' gaps, as in Newton), each core point kind keeps
its closest (face, edge or vertex: the closest point of the whole surface), a sphere and a capsule end then up to
``MAX_FACE_CONTACTS`` face contacts more whose normals differ from every normal it kept by more than
``acos(NORMAL_MERGE_COS)`` (a foot in the corner of a step gets the tread and the riser; the edge points of the
triangles around a foot on flat ground are no local minimum of the distance to the surface, so one contact), and a
capsule's middle contact is kept only where its normal differs so from both ends' closest or it is
``MIDDLE_DEEPER`` deeper than theirs (a ridge or a bump under the capsule, not the face its ends lie on, where the
segment's closest point is an end). At most 3 contacts per sphere, 7 per capsule.
"""

from __future__ import annotations

import newton
import numpy as np
import warp as wp

MAX_FACE_CONTACTS = wp.constant(2)  # after the closest, per sphere / capsule end
NORMAL_MERGE_COS = wp.constant(0.95)  # kept contacts' normals differ by > 18 deg
MIDDLE_DEEPER = wp.constant(0.001)  # m: a capsule's middle contact along an end's normal must be this much deeper
_NO_CONTACT = wp.constant(1.0e9)
_END_A = wp.constant(0)  # core point kinds: a sphere's centre or a capsule's -z end
_END_B = wp.constant(1)  # a capsule's +z end
_MIDDLE = wp.constant(2)  # a capsule's point closest to each triangle
_CAPSULE = wp.constant(int(newton.GeoType.CAPSULE))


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
def barycentric(x: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
    """Barycentric coordinates (of a, b, c) of ``x`` projected on the plane of triangle ``abc`` (affine in x)."""
    v0 = b - a
    v1 = c - a
    v2 = x - a
    d00 = wp.dot(v0, v0)
    d01 = wp.dot(v0, v1)
    d11 = wp.dot(v1, v1)
    d20 = wp.dot(v2, v0)
    d21 = wp.dot(v2, v1)
    inv = 1.0 / (d00 * d11 - d01 * d01)
    v = (d11 * d20 - d01 * d21) * inv
    w = (d00 * d21 - d01 * d20) * inv
    return wp.vec3(1.0 - v - w, v, w)


@wp.func
def closest_points_segment_segment(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3):
    """The closest points (on ``p1 q1``, on ``p2 q2``) of two segments (Ericson 5.1.9)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    s = float(0.0)
    t = float(0.0)
    if a <= 1.0e-12:
        if e > 1.0e-12:
            t = wp.clamp(f / e, 0.0, 1.0)
    else:
        c = wp.dot(d1, r)
        if e <= 1.0e-12:
            s = wp.clamp(-c / a, 0.0, 1.0)
        else:
            b = wp.dot(d1, d2)
            denom = a * e - b * b
            if denom > 1.0e-12:
                s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = wp.clamp(-c / a, 0.0, 1.0)
            elif t > 1.0:
                t = 1.0
                s = wp.clamp((b - c) / a, 0.0, 1.0)
    return p1 + d1 * s, p2 + d2 * t


@wp.func
def inside(w: wp.vec3) -> int:
    """1 where barycentric coordinates ``w`` lie inside their triangle."""
    if w[0] >= 0.0 and w[1] >= 0.0 and w[2] >= 0.0:
        return 1
    return 0


@wp.func
def segment_point_closest_to_triangle(
    p: wp.vec3, q: wp.vec3, bp: wp.vec3, bq: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3, n: wp.vec3
) -> wp.vec3:
    """The point of segment ``p q`` (barycentric coordinates ``bp``, ``bq`` of its ends, affine along it) closest to
    triangle ``abc`` (unit normal ``n``): where it pierces the triangle, else the closest of its ends over the face
    (projection inside) and of its closest points to the three edges."""
    sp = wp.dot(p - a, n)
    sq = wp.dot(q - a, n)
    if sp * sq < 0.0:
        t = sp / (sp - sq)
        if inside(bp + (bq - bp) * t) == 1:
            return p + (q - p) * t
    best = p
    best_d = float(1.0e30)
    if inside(bp) == 1:
        best_d = wp.abs(sp)
    if inside(bq) == 1 and wp.abs(sq) < best_d:
        best = q
        best_d = wp.abs(sq)
    for e in range(3):
        e0 = a
        e1 = b
        if e == 1:
            e0 = b
            e1 = c
        elif e == 2:
            e0 = c
            e1 = a
        x, y = closest_points_segment_segment(p, q, e0, e1)
        d = wp.length(x - y)
        if d < best_d:
            best = x
            best_d = d
    return best


@wp.func
def distance_to_segment_xy(x: wp.vec3, p: wp.vec3, q: wp.vec3) -> float:
    """Horizontal (x, y) distance of ``x`` to segment ``p q`` projected on the xy plane."""
    d = wp.vec2(q[0] - p[0], q[1] - p[1])
    r = wp.vec2(x[0] - p[0], x[1] - p[1])
    dd = wp.dot(d, d)
    t = float(0.0)
    if dd > 1.0e-12:
        t = wp.clamp(wp.dot(r, d) / dd, 0.0, 1.0)
    return wp.length(r - t * d)


@wp.func
def deepest_segment_point_in_prism(p: wp.vec3, q: wp.vec3, bp: wp.vec3, bq: wp.vec3, n: wp.vec3):
    """(point, found) of segment ``p q`` (barycentric coordinates ``bp``, ``bq`` of its ends in a triangle of unit
    normal ``n``) inside the triangle's prism (its projection on the plane inside the triangle) that lies deepest
    along ``-n``; ``found`` 0 where no part of the segment projects into the triangle."""
    t0 = float(0.0)
    t1 = float(1.0)
    for k in range(3):  # clip t in [0, 1] to bary_k(t) = bp_k + t (bq_k - bp_k) >= 0
        d = bq[k] - bp[k]
        if wp.abs(d) < 1.0e-12:
            if bp[k] < 0.0:
                t1 = -1.0
        elif d > 0.0:
            t0 = wp.max(t0, -bp[k] / d)
        else:
            t1 = wp.min(t1, -bp[k] / d)
    if t0 > t1:
        return p, 0
    x0 = p + (q - p) * t0
    x1 = p + (q - p) * t1
    if wp.dot(x1 - x0, n) < 0.0:
        return x1, 1
    return x0, 1


@wp.func
def sphere_triangle_contact(c: wp.vec3, radius: float, a: wp.vec3, b: wp.vec3, d: wp.vec3, n: wp.vec3):
    """(separation m, unit normal terrain -> sphere, terrain point, face) of a sphere and one heightfield triangle
    prism (unit upward normal ``n``); ``face`` 1 where the terrain point lies inside the triangle (normal = the
    triangle's), 0 on an edge or a vertex; separation ``_NO_CONTACT`` where the triangle gives none (see the module
    docstring)."""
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


@wp.struct
class Heightfield:
    """The terrain heightfield shape, Newton's layout (``newton/_src/utils/heightfield.py``)."""

    elevation: wp.array[wp.float32]  # normalised [0, 1], rows along y
    offset: int
    nrow: int
    ncol: int
    hx: float  # half extents, m
    hy: float
    min_z: float
    max_z: float
    xform: wp.transform  # heightfield frame -> world


@wp.func
def heightfield_vertex(hf: Heightfield, row: int, col: int, dx: float, dy: float) -> wp.vec3:
    """Grid vertex (row along y, col along x, spacing ``dx``, ``dy``) in the heightfield's frame, Newton's layout
    and elevation scaling."""
    z = hf.min_z + hf.elevation[hf.offset + row * hf.ncol + col] * (hf.max_z - hf.min_z)
    return wp.vec3(-hf.hx + float(col) * dx, -hf.hy + float(row) * dy, z)


@wp.struct
class ContactOut:
    """The ``newton.Contacts`` arrays written (Newton's writer format, ``newton/_src/sim/collide.py``)."""

    count: wp.array[int]
    capacity: int
    shape0: wp.array[int]
    shape1: wp.array[int]
    point0: wp.array[wp.vec3]
    point1: wp.array[wp.vec3]
    offset0: wp.array[wp.vec3]
    offset1: wp.array[wp.vec3]
    normal: wp.array[wp.vec3]
    margin0: wp.array[float]
    margin1: wp.array[float]
    tids: wp.array[int]


@wp.func
def write_contact(
    out: ContactOut,
    terrain_shape: int,
    shape: int,
    X_bw: wp.transform,
    hf: Heightfield,
    margin_t: float,
    radius: float,
    core: wp.vec3,
    q: wp.vec3,
    n: wp.vec3,
):
    """Append one contact: terrain point ``q``, core point ``core`` and normal ``n`` in the heightfield's frame;
    point0 on the terrain (world frame, body -1), point1 the core point in the shape's body frame, offsets =
    (radius + margin) x normal."""
    n_w = wp.transform_vector(hf.xform, n)
    idx = wp.atomic_add(out.count, 0, 1)
    if idx < out.capacity:
        out.shape0[idx] = terrain_shape
        out.shape1[idx] = shape
        out.point0[idx] = wp.transform_point(hf.xform, q)
        out.point1[idx] = wp.transform_point(X_bw, wp.transform_point(hf.xform, core))
        out.offset0[idx] = margin_t * n_w
        out.offset1[idx] = wp.transform_vector(X_bw, -radius * n_w)
        out.normal[idx] = n_w
        out.margin0[idx] = margin_t
        out.margin1[idx] = radius
        out.tids[idx] = 0


@wp.func
def contact_pass(
    hf: Heightfield,
    kind: int,
    end_a: wp.vec3,
    end_b: wp.vec3,
    radius: float,
    margin_t: float,
    gap: float,
    k: int,
    kept0: wp.vec3,
    kept1: wp.vec3,
    end_normal_a: wp.vec3,
    end_sep_a: float,
    end_normal_b: wp.vec3,
    end_sep_b: float,
):
    """One selection pass of core point kind ``kind`` over the cells within reach: (separation, normal, terrain
    point, core point, face candidates within the gap) of the closest candidate allowed at pass ``k`` (0: any
    feature; later: face contacts whose normals differ from ``kept0`` / ``kept1``; a capsule's middle: unlike its
    ends' closest contacts ``end_normal_*`` unless ``MIDDLE_DEEPER`` deeper); separation ``_NO_CONTACT`` if none."""
    best = float(_NO_CONTACT)
    best_n = wp.vec3(0.0, 0.0, 1.0)
    best_q = wp.vec3(0.0)
    best_c = end_a
    faces = int(0)
    reach = radius + margin_t + gap
    dx = 2.0 * hf.hx / float(hf.ncol - 1)
    dy = 2.0 * hf.hy / float(hf.nrow - 1)
    lo = end_a
    hi = end_a
    if kind == _END_B:
        lo = end_b
        hi = end_b
    elif kind == _MIDDLE:
        lo = wp.min(end_a, end_b)
        hi = wp.max(end_a, end_b)
    col0 = wp.max(int(wp.floor((lo[0] - reach + hf.hx) / dx)), 0)
    col1 = wp.min(int(wp.floor((hi[0] + reach + hf.hx) / dx)), hf.ncol - 2)
    row0 = wp.max(int(wp.floor((lo[1] - reach + hf.hy) / dy)), 0)
    row1 = wp.min(int(wp.floor((hi[1] + reach + hf.hy) / dy)), hf.nrow - 2)
    for row in range(row0, row1 + 1):
        for col in range(col0, col1 + 1):
            p00 = heightfield_vertex(hf, row, col, dx, dy)
            p10 = heightfield_vertex(hf, row, col + 1, dx, dy)
            p01 = heightfield_vertex(hf, row + 1, col, dx, dy)
            p11 = heightfield_vertex(hf, row + 1, col + 1, dx, dy)
            # cells wholly lower than reach below the core, or (a capsule's middle) farther than reach from its
            # segment across: no contact
            if lo[2] - reach > wp.max(wp.max(p00[2], p10[2]), wp.max(p01[2], p11[2])):
                continue
            if kind == _MIDDLE:
                if distance_to_segment_xy(0.5 * (p00 + p11), end_a, end_b) > reach + 0.5 * wp.sqrt(dx * dx + dy * dy):
                    continue
            for t in range(2):  # Newton's split: (p00, p10, p11) and (p00, p11, p01)
                v1 = p11
                v2 = p01
                if t == 0:
                    v1 = p10
                    v2 = p11
                n_t = wp.normalize(wp.cross(v1 - p00, v2 - p00))
                core = end_a
                if kind == _END_B:
                    core = end_b
                elif kind == _MIDDLE:
                    # inside the triangle's prism below its plane: the deepest such point (a penetration depth
                    # along n), else the segment's point closest to the triangle
                    ba = barycentric(end_a, p00, v1, v2)
                    bb = barycentric(end_b, p00, v1, v2)
                    core, found = deepest_segment_point_in_prism(end_a, end_b, ba, bb, n_t)
                    if found == 0 or wp.dot(core - p00, n_t) >= 0.0:
                        core = segment_point_closest_to_triangle(end_a, end_b, ba, bb, p00, v1, v2, n_t)
                sep, nrm, q, face = sphere_triangle_contact(core, radius, p00, v1, v2, n_t)
                sep = sep - margin_t
                ok = sep < gap and sep < best
                if k > 0 and face == 0:  # beyond the closest: face contacts only
                    ok = False
                if k > 0 and wp.dot(nrm, kept0) > NORMAL_MERGE_COS:
                    ok = False
                if k > 1 and wp.dot(nrm, kept1) > NORMAL_MERGE_COS:
                    ok = False
                if kind == _MIDDLE:  # the face an end lies on: no contact of its own unless deeper
                    if wp.dot(nrm, end_normal_a) > NORMAL_MERGE_COS and sep > end_sep_a - MIDDLE_DEEPER:
                        ok = False
                    if wp.dot(nrm, end_normal_b) > NORMAL_MERGE_COS and sep > end_sep_b - MIDDLE_DEEPER:
                        ok = False
                if face == 1 and sep < gap:
                    faces += 1
                if ok:
                    best = sep
                    best_n = nrm
                    best_q = q
                    best_c = core
    return best, best_n, best_q, best_c, faces


@wp.kernel(enable_backward=False)
def leg_heightfield_contacts_kernel(
    body_q: wp.array[wp.transform],
    shape_body: wp.array[int],
    shape_type: wp.array[int],
    shape_transform: wp.array[wp.transform],
    shape_scale: wp.array[wp.vec3],
    shape_gap: wp.array[float],
    shape_margin: wp.array[float],
    shapes: wp.array[int],
    terrain_shape: int,
    hf: Heightfield,
    out: ContactOut,
):
    """One thread per core point kind (0: a sphere's centre / a capsule's -z end, 1: its +z end, 2: its middle) of
    each sphere / capsule (``shapes``, global shape ids): their contacts with the heightfield."""
    i, kind = wp.tid()
    shape = shapes[i]
    half = float(0.0)
    if shape_type[shape] == _CAPSULE:
        half = shape_scale[shape][1]
    elif kind > _END_A:
        return
    X_wb = body_q[shape_body[shape]]
    X_ts = wp.transform_multiply(wp.transform_inverse(hf.xform), wp.transform_multiply(X_wb, shape_transform[shape]))
    end_a = wp.transform_point(X_ts, wp.vec3(0.0, 0.0, -half))  # core ends in the heightfield's frame
    end_b = wp.transform_point(X_ts, wp.vec3(0.0, 0.0, half))
    margin_t = shape_margin[terrain_shape]
    radius = shape_scale[shape][0] + shape_margin[shape]  # the core's offset to the contact surface
    gap = shape_gap[terrain_shape] + shape_gap[shape]
    zero = wp.vec3(0.0)
    no = float(_NO_CONTACT)
    passes = 1 + MAX_FACE_CONTACTS
    end_normal_a = zero  # the closest contact of each end, which a capsule's middle contact must differ from
    end_normal_b = zero
    end_sep_a = no
    end_sep_b = no
    if kind == _MIDDLE:
        passes = 1
        end_sep_a, end_normal_a, _qa, _ca, _fa = contact_pass(
            hf, _END_A, end_a, end_b, radius, margin_t, gap, 0, zero, zero, zero, no, zero, no
        )
        end_sep_b, end_normal_b, _qb, _cb, _fb = contact_pass(
            hf, _END_B, end_a, end_b, radius, margin_t, gap, 0, zero, zero, zero, no, zero, no
        )
    X_bw = wp.transform_inverse(X_wb)
    kept0 = zero
    kept1 = zero
    faces = int(0)  # face candidates within the gap, counted in the first pass
    for k in range(passes):
        if k > faces:  # each pass after the first finds one more of the first pass's face candidates at most
            break
        best, best_n, best_q, best_c, found = contact_pass(
            hf,
            kind,
            end_a,
            end_b,
            radius,
            margin_t,
            gap,
            k,
            kept0,
            kept1,
            end_normal_a,
            end_sep_a,
            end_normal_b,
            end_sep_b,
        )
        if best >= _NO_CONTACT:
            break
        if k == 0:
            kept0 = best_n
            faces = found
        else:
            kept1 = best_n
        write_contact(out, terrain_shape, shape, X_bw, hf, margin_t, radius, best_c, best_q, best_n)


class LegHeightfieldContacts:
    """Closed-form sphere and capsule / heightfield contacts for ``model`` (see the module docstring).

    Args:
        model: the finalized model: one static heightfield shape (body -1).
        shapes: global ids of the sphere and capsule shapes to collide with it (every world's feet and shanks).
    """

    def __init__(self, model: newton.Model, shapes: np.ndarray):
        types = model.shape_type.numpy()
        bodies = model.shape_body.numpy()
        terrain = np.flatnonzero(types == int(newton.GeoType.HFIELD))
        if terrain.size != 1 or bodies[terrain[0]] != -1:
            raise ValueError(
                f"LegHeightfieldContacts needs exactly one static heightfield shape; the model has "
                f"{terrain.size} heightfield shapes (bodies {bodies[terrain].tolist()})"
            )
        shapes = np.asarray(shapes, dtype=np.int32).ravel()
        other = shapes[(types[shapes] != int(newton.GeoType.SPHERE)) & (types[shapes] != int(newton.GeoType.CAPSULE))]
        if other.size:
            raise ValueError(f"LegHeightfieldContacts: shapes {other[:8].tolist()} are neither spheres nor capsules")
        self.terrain_shape = int(terrain[0])
        self.shapes = shapes
        hfd = model.heightfield_data.numpy()[int(model.shape_heightfield_index.numpy()[self.terrain_shape])]
        hf = Heightfield()
        hf.elevation = model.heightfield_elevations
        hf.offset, hf.nrow, hf.ncol = int(hfd["data_offset"]), int(hfd["nrow"]), int(hfd["ncol"])
        hf.hx, hf.hy, hf.min_z, hf.max_z = float(hfd["hx"]), float(hfd["hy"]), float(hfd["min_z"]), float(hfd["max_z"])
        hf.xform = wp.transform(*model.shape_transform.numpy()[self.terrain_shape])
        self._hf = hf
        self._shapes = wp.array(shapes, dtype=int, device=model.device)
        self._out, self._out_of = None, None  # ContactOut of the Contacts last written
        self.model = model

    def pipeline_shape_pairs(self) -> wp.array:
        """The model's explicit shape pairs without these shapes' terrain pairs, for ``CollisionPipeline(
        shape_pairs_filtered=...)``."""
        pairs = self.model.shape_contact_pairs.numpy()
        mine = np.zeros(self.model.shape_count, dtype=bool)
        mine[self.shapes] = True
        t = self.terrain_shape
        drop = ((pairs[:, 0] == t) & mine[pairs[:, 1]]) | ((pairs[:, 1] == t) & mine[pairs[:, 0]])
        if drop.sum() != self.shapes.size:
            raise ValueError(
                f"LegHeightfieldContacts: the model's contact pairs hold {int(drop.sum())} terrain pairs "
                f"of the {self.shapes.size} shapes, expected one each"
            )
        return wp.array(pairs[~drop], dtype=wp.vec2i, device=self.model.device)

    def launch(self, state: newton.State, contacts: newton.Contacts) -> None:
        """Append the shapes' contacts to ``contacts`` (after the pipeline's pass at the same ``state``)."""
        m = self.model
        if self._out is None or self._out_of is not contacts:
            self._out, self._out_of = self._contact_out(contacts), contacts
        wp.launch(
            leg_heightfield_contacts_kernel,
            dim=(self.shapes.size, 3),
            inputs=[
                state.body_q,
                m.shape_body,
                m.shape_type,
                m.shape_transform,
                m.shape_scale,
                m.shape_gap,
                m.shape_margin,
                self._shapes,
                self.terrain_shape,
                self._hf,
                self._out,
            ],
            device=m.device,
        )

    @staticmethod
    def _contact_out(contacts: newton.Contacts) -> ContactOut:
        out = ContactOut()
        out.count, out.capacity = contacts.rigid_contact_count, contacts.rigid_contact_max
        out.shape0, out.shape1 = contacts.rigid_contact_shape0, contacts.rigid_contact_shape1
        out.point0, out.point1 = contacts.rigid_contact_point0, contacts.rigid_contact_point1
        out.offset0, out.offset1 = contacts.rigid_contact_offset0, contacts.rigid_contact_offset1
        out.normal = contacts.rigid_contact_normal
        out.margin0, out.margin1 = contacts.rigid_contact_margin0, contacts.rigid_contact_margin1
        out.tids = contacts.rigid_contact_tids
        return out
