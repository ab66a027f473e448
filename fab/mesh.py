"""A ``Solid`` as a watertight triangle mesh: adaptive top surface, walls, flat bottom, frame, hole.

The top surface is triangulated adaptively with hmm's greedy insertion (pydelatin): vertices are
grid nodes, added where the surface is farthest from the current triangulation until every grid node
is within ``max_error_mm`` of it vertically. The walls go straight down from the top's border to the
bottom corners and the bottom is one flat rectangle. Frame and hanging hole are manifold3d booleans.
Every mesh is checked as a closed, oriented 2-manifold by manifold3d and as a volume by trimesh
before anyone may write it. ``grid_mesh`` (two triangles per grid cell) is the reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fab.errors import FabError
from fab.progress import Progress, no_progress
from fab.solid import Solid

FORMATS = ("stl", "3mf", "obj")


@dataclass(frozen=True)
class Mesh:
    """A checked closed 2-manifold in millimetres (vertices (N, 3) float64, triangles (M, 3) int64)."""

    vertices: np.ndarray
    triangles: np.ndarray

    @property
    def volume_mm3(self) -> float:
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.triangles, process=False)


def default_max_error_mm(printer) -> float:
    """Half the printer's thinnest layer: finer than that no print can show (10 µm on the UM2)."""
    return printer.layers.min_mm / 2


def top_surface(solid: Solid, max_error_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Adaptive triangulation of ``solid.top_mm``: (vertices (N, 3) mm, triangles (M, 3)), CCW from above.

    Every grid node is within ``max_error_mm`` (vertically) of the triangulated surface.
    """
    from pydelatin import Delatin

    if not max_error_mm > 0:
        raise FabError("--max-error-mm", f"{max_error_mm!r}: must be more than zero")
    tin = Delatin(np.ascontiguousarray(solid.top_mm, dtype=np.float64), max_error=float(max_error_mm))
    # hmm reports x = column and y = rows-1-row, the Solid's own axes in grid steps.
    xy = np.rint(tin.vertices[:, :2]).astype(np.int64)
    col, row = xy[:, 0], solid.rows - 1 - xy[:, 1]
    return _node_vertices(solid, row, col), tin.triangles.astype(np.int64)


def grid_top_surface(solid: Solid) -> tuple[np.ndarray, np.ndarray]:
    """The reference: every grid node a vertex, two triangles per cell (CCW from above)."""
    rows, cols = solid.rows, solid.cols
    row, col = np.divmod(np.arange(rows * cols), cols)
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:], idx[:-1, :-1]  # a at lower-left (row+1)
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return _node_vertices(solid, row, col), tris


def _node_vertices(solid: Solid, row: np.ndarray, col: np.ndarray) -> np.ndarray:
    return np.column_stack([col * solid.pitch_mm, (solid.rows - 1 - row) * solid.pitch_mm, solid.top_mm[row, col]])


def close_top(solid: Solid, vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Walls straight down from the top surface's border and a flat bottom at z = 0.

    The top must cover the rectangle [0, width] × [0, depth] with its border vertices on its sides.
    Each wall is the polygon (top border chain, two bottom corners), triangulated in its own plane.
    """
    import manifold3d

    w, d = solid.width_mm, solid.depth_mm
    n = len(vertices)
    corners = np.array([[0, 0, 0], [w, 0, 0], [w, d, 0], [0, d, 0]], dtype=np.float64)
    eps = solid.pitch_mm * 1e-6
    x, y = vertices[:, 0], vertices[:, 1]
    # (the side's top vertices, coordinate along the side, its bottom corners), each side walked
    # so that its polygon in (along, z) is CCW seen from outside the solid
    sides = [
        (np.flatnonzero(np.abs(y) < eps), x, 0, 1),  # front, y = 0: along +x
        (np.flatnonzero(np.abs(x - w) < eps), y, 1, 2),  # right, x = w: along +y
        (np.flatnonzero(np.abs(y - d) < eps), -x, 2, 3),  # back, y = d: along -x
        (np.flatnonzero(np.abs(x) < eps), -y, 3, 0),  # left, x = 0: along -y
    ]
    walls = []
    for on_side, along, c0, c1 in sides:
        chain = on_side[np.argsort(along[on_side])]
        if len(chain) < 2:
            raise RuntimeError("the top surface does not reach the solid's corners")
        # polygon CCW seen from outside: bottom corner c0, bottom corner c1, then the top chain back
        s = along[chain] - along[chain[0]]
        poly = np.concatenate([[[0.0, 0.0], [s[-1], 0.0]], np.column_stack([s, vertices[chain, 2]])[::-1]])
        ids = np.concatenate([[n + c0, n + c1], chain[::-1]])
        tri = manifold3d.triangulate([poly])
        walls.append(ids[np.asarray(tri, dtype=np.int64)])
    bottom = np.array([[n + 0, n + 2, n + 1], [n + 0, n + 3, n + 2]])  # facing down
    all_v = np.concatenate([vertices, corners])
    return all_v, np.concatenate([triangles, *walls, bottom])


def relief_mesh(solid: Solid, max_error_mm: float, *, progress: Progress = no_progress) -> Mesh:
    """The solid as a checked closed mesh whose top is within ``max_error_mm`` of every grid node."""
    progress("triangulating the relief", None)
    top = top_surface(solid, max_error_mm)
    progress("triangulating the relief", 0.4)
    mesh = _closed_solid(solid, top, max_error_mm, "the relief mesh")
    progress("triangulating the relief", 1.0)
    return mesh


def grid_mesh(solid: Solid, hole_error_mm: float = 0.01) -> Mesh:
    """The reference: the same solid with every grid node a vertex of its top."""
    return _closed_solid(solid, grid_top_surface(solid), hole_error_mm, "the grid mesh")


def _closed_solid(solid: Solid, top, max_error_mm: float, what: str) -> Mesh:
    """Walls and bottom under ``top``, then the frame added and the holes cut (manifold3d)."""
    import manifold3d

    body = _manifold(*close_top(solid, *top), solid.pitch_mm, what)
    if solid.frame is not None:
        f = solid.frame
        outer = manifold3d.Manifold.cube([solid.width_mm, solid.depth_mm, f.top_mm])
        inner = manifold3d.Manifold.cube([solid.width_mm - 2 * f.width_mm, solid.depth_mm - 2 * f.width_mm, f.top_mm + 2])
        body = body + (outer - inner.translate([f.width_mm, f.width_mm, -1]))
    if solid.cut_mm is not None:  # a cut-out relief: only what lies inside the cut, walls along it
        prism = manifold3d.CrossSection(cut_outline_mm(solid)).extrude(solid.height_mm + 2).translate([0, 0, -1])
        body = body ^ prism
    for hole in solid.holes:
        # segments positionally: the keyword is circular_segments before manifold3d 4, quality from 4 on
        cylinder = manifold3d.Manifold.cylinder(
            solid.height_mm + 2, hole.radius_mm, -1.0, circle_segments(hole.radius_mm, max_error_mm))
        body = body - cylinder.translate([hole.center_x_mm, hole.center_y_mm, -1])
    return checked_mesh(body, what)


CUT_SUBDIVISION = 4  # the cut's outline is traced on a grid this much finer than the nodes


def cut_outline_mm(solid: Solid) -> list[np.ndarray]:
    """The zero line of the bilinear ``solid.cut_mm`` as closed polygons (x, y in mm), material on
    their left (counter-clockwise around it). Traced by marching squares on the bilinear surface
    sampled ``CUT_SUBDIVISION`` times finer than the nodes, so the polygons follow the line the
    slicer cuts along to a small fraction of a node; beyond the grid counts as no material (the
    mesh's rectangle clips it)."""
    from skimage.measure import find_contours

    k = CUT_SUBDIVISION
    field = _bilinear_upsample(np.asarray(solid.cut_mm, np.float64), k)
    field = np.pad(field, 1, constant_values=-solid.pitch_mm)
    polygons = []
    for contour in find_contours(field, 0.0):
        if len(contour) < 4:
            continue
        rows, cols = (contour[:, 0] - 1) / k, (contour[:, 1] - 1) / k
        xy = np.column_stack([cols * solid.pitch_mm, (solid.rows - 1 - rows) * solid.pitch_mm])
        if np.allclose(xy[0], xy[-1]):
            xy = xy[:-1]
        if not _material_on_left(field, contour, k):
            xy = xy[::-1]
        polygons.append(np.ascontiguousarray(xy))
    if not polygons:
        raise RuntimeError("the cut-out relief has no outline")
    return polygons


def _bilinear_upsample(grid: np.ndarray, k: int) -> np.ndarray:
    """``grid`` at k× the node density, exactly its bilinear interpolation (nodes kept)."""
    def along(a, axis):
        n = a.shape[axis]
        t = np.arange((n - 1) * k + 1) / k
        i = np.minimum(np.floor(t).astype(np.intp), n - 2)
        f = (t - i).reshape([-1 if ax == axis else 1 for ax in range(a.ndim)])
        return np.take(a, i, axis) * (1 - f) + np.take(a, i + 1, axis) * f

    return along(along(grid, 0), 1)


def _material_on_left(field: np.ndarray, contour: np.ndarray, k: int) -> bool:
    """Whether the polygon (contour in field indices, taken to x = col, y = -row) has the positive
    side of ``field`` on its left: sampled a little to each side of its longest segment."""
    d = np.diff(contour, axis=0)
    j = int(np.argmax(np.hypot(d[:, 0], d[:, 1])))
    mid = contour[j] + d[j] / 2
    # left of (dx, dy) in x-right / y-up is (-dy, dx); with x = col, y = -row: d_row = -dy, d_col = dx
    d_col, d_row = d[j, 1], d[j, 0]
    dx, dy = d_col, -d_row
    lx, ly = -dy, dx
    norm = math.hypot(lx, ly) or 1.0
    off = 0.25 / norm
    left = (mid[0] - ly * off, mid[1] + lx * off)  # back to (row, col): row = -y
    right = (mid[0] + ly * off, mid[1] - lx * off)
    return _sample(field, *left) > _sample(field, *right)


def _sample(field: np.ndarray, r: float, c: float) -> float:
    r = min(max(r, 0.0), field.shape[0] - 1.0)
    c = min(max(c, 0.0), field.shape[1] - 1.0)
    r0, c0 = min(int(r), field.shape[0] - 2), min(int(c), field.shape[1] - 2)
    tr, tc = r - r0, c - c0
    return float((field[r0, c0] * (1 - tc) + field[r0, c0 + 1] * tc) * (1 - tr)
                 + (field[r0 + 1, c0] * (1 - tc) + field[r0 + 1, c0 + 1] * tc) * tr)


def circle_segments(radius_mm: float, max_error_mm: float) -> int:
    """Sides of a polygon whose flats stay within ``max_error_mm`` of the circle (at least 12)."""
    if radius_mm <= max_error_mm:
        return 12
    return int(min(1024, max(12, math.ceil(math.pi / math.acos(1 - max_error_mm / radius_mm)))))


def _manifold(vertices: np.ndarray, triangles: np.ndarray, pitch_mm: float, what: str):
    import manifold3d

    vertices, triangles = _z_order(vertices, triangles, pitch_mm)
    try:  # manifold3d 4 raises on a broken mesh; 2 and 3 return it with an error status
        m = manifold3d.Manifold(manifold3d.Mesh64(vert_properties=vertices, tri_verts=triangles))
    except getattr(manifold3d, "ManifoldError", ()) as e:
        raise RuntimeError(f"{what} is not a closed 2-manifold: manifold3d says {e.code.name}") from None
    if m.status() != manifold3d.Error.NoError:
        raise RuntimeError(f"{what} is not a closed 2-manifold: manifold3d says {m.status().name}")
    return m


def _z_order(vertices: np.ndarray, triangles: np.ndarray, pitch_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The same mesh with vertices in Morton (Z) order of their grid position and triangles by their
    lowest vertex. manifold3d sorts its input into spatial order itself, but hmm's insertion order
    is scattered: a mesh already in order halves manifold3d's construction time (cache misses)."""
    q = np.rint(vertices[:, :2] / pitch_mm).astype(np.uint64)
    order = np.argsort(_spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    tris = rank[triangles]
    tris = tris[np.argsort(tris.min(axis=1))]
    return np.ascontiguousarray(vertices[order], dtype=np.float64), np.ascontiguousarray(tris, dtype=np.uint64)


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """The low 21 bits of ``v`` (uint64) moved to the even bit positions (for Morton codes)."""
    v = v & np.uint64(0x1FFFFF)
    for shift, mask in ((16, 0x0000FFFF0000FFFF), (8, 0x00FF00FF00FF00FF), (4, 0x0F0F0F0F0F0F0F0F),
                        (2, 0x3333333333333333), (1, 0x5555555555555555)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def checked_mesh(manifold, what: str) -> Mesh:
    """The manifold's mesh, after manifold3d and trimesh both agree it is a closed solid."""
    import manifold3d
    import trimesh

    if manifold.status() != manifold3d.Error.NoError or manifold.is_empty():
        raise RuntimeError(f"{what} is not a closed 2-manifold: manifold3d says {manifold.status().name}")
    out = manifold.to_mesh64()
    mesh = Mesh(np.asarray(out.vert_properties)[:, :3].astype(np.float64), np.asarray(out.tri_verts).astype(np.int64))
    # trimesh's is_volume less its mass properties (a third of the check's time): watertight and
    # consistently wound by trimesh's edge graph, finite, and enclosing a positive volume.
    tm = trimesh.Trimesh(mesh.vertices, mesh.triangles, process=False)
    watertight, winding = tm.is_watertight, tm.is_winding_consistent
    if not (watertight and winding and np.isfinite(mesh.vertices).all() and mesh.volume_mm3 > 0):
        raise RuntimeError(f"{what} is not a volume by trimesh (watertight {watertight}, winding {winding}, "
                           f"volume {mesh.volume_mm3:g} mm³)")
    return mesh


def write_mesh(mesh: Mesh, out, name: str) -> Path:
    """Write ``mesh`` as ``name`` (format by suffix: .stl binary, .3mf in millimetres, .obj) into the
    ``fab.outputs.OutputSet`` ``out``; the file appears only when the whole set is complete."""
    fmt = Path(name).suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise FabError(name, f"unknown mesh format '.{fmt}' (use .stl, .3mf or .obj)")
    tmp = out.path(name)
    tm = mesh.to_trimesh()
    data = tm.export(file_type=fmt)
    if fmt == "3mf":
        from slicer.thumbnail import mesh_png, with_3mf_thumbnail

        data = with_3mf_thumbnail(data, mesh_png(mesh.vertices, mesh.triangles))
    (tmp.write_bytes if isinstance(data, bytes) else tmp.write_text)(data)
    return tmp


def surface_at_nodes(vertices: np.ndarray, triangles: np.ndarray, solid: Solid) -> np.ndarray:
    """The height of a top-surface triangulation (vertices in mm) at every grid node of ``solid``.

    Used to measure the vertical error against the grid; NaN where no triangle covers a node.
    """
    from fab.raster import rasterize

    cols_f = vertices[:, 0] / solid.pitch_mm
    rows_f = (solid.rows - 1) - vertices[:, 1] / solid.pitch_mm
    z = rasterize(np.column_stack([cols_f, rows_f]), vertices[:, 2], triangles, (solid.rows, solid.cols), nearest="max")
    return z


def max_vertical_error_mm(vertices: np.ndarray, triangles: np.ndarray, solid: Solid) -> float:
    """Largest |mesh - grid| over the grid nodes (the grid mesh is exact at the nodes)."""
    z = surface_at_nodes(vertices, triangles, solid)
    if np.isnan(z).any():
        raise RuntimeError("the triangulation leaves grid nodes uncovered")
    return float(np.max(np.abs(z - solid.top_mm)))
