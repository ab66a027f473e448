"""Thumbnails in the G-code (PrusaSlicer's block, 300x300 and 32x32) and in the 3MF, decoded back."""

from __future__ import annotations

import io
import zipfile

import cv2
import numpy as np
import pytest
import trimesh

import profiles
import slicer
from fab.mesh import Mesh, write_mesh
from fab.outputs import OutputSet
from fab.solid import make_solid
from printer import gcode as pgcode
from slicer import gcode, thumbnail


def _decode(png: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None
    return image


def _shaded_reference(h, pitch, exaggerate=3.0):
    """Per pixel, by hand: central differences, the normal, Lambert light, clay colour (BGR)."""
    rows, cols = h.shape
    out = np.zeros((rows, cols, 3))
    for r in range(rows):
        for c in range(cols):
            def at(rr, cc):
                return h[min(max(rr, 0), rows - 1), min(max(cc, 0), cols - 1)] * exaggerate
            dx = (at(r, c + 1) - at(r, c - 1)) / ((min(c + 1, cols - 1) - max(c - 1, 0)) * pitch)
            dy = (at(r + 1, c) - at(r - 1, c)) / ((min(r + 1, rows - 1) - max(r - 1, 0)) * pitch)
            n = np.array([-dx, dy, 1.0])
            n /= np.linalg.norm(n)
            light = max(0.0, min(1.0, float(n @ thumbnail.LIGHT)))
            out[r, c] = thumbnail.CLAY_BGR * (0.3 + 0.7 * light) * 255.0
    return out


def test_shading_matches_a_per_pixel_reference_and_faces_the_light():
    r, c = np.mgrid[0:20, 0:20]
    h = np.sin(c / 3.0) + 0.5 * np.cos(r / 4.0)
    image = thumbnail.shaded(h, 0.5, 20).astype(float)  # 20 px: no resampling
    assert np.abs(image[..., :3] - _shaded_reference(h, 0.5)).max() <= 1.0
    assert (image[..., 3] == 255).all()
    # a ridge lit from the upper left: its left flank is brighter than its right one
    ridge = -np.abs(np.arange(40) - 20.0)[None, :].repeat(40, axis=0) * 0.2
    lit = thumbnail.shaded(ridge, 0.5, 40)[..., 2].astype(int)
    assert lit[:, 5:15].mean() > lit[:, 25:35].mean() + 30


def test_off_the_solid_is_transparent_and_the_map_is_centred():
    h = np.full((10, 30), np.nan)
    h[:, 10:20] = 1.0
    image = thumbnail.shaded(h, 1.0, 300)
    assert image.shape == (300, 300, 4)
    alpha = image[..., 3] > 127
    ys, xs = np.nonzero(alpha)
    assert 95 <= xs.min() <= 105 and 195 <= xs.max() <= 205  # the middle third of the width
    assert 95 <= ys.min() <= 105 and 195 <= ys.max() <= 205  # 10 rows of 30 → centred band of 100
    assert not alpha[:90].any() and not alpha[210:].any()


@pytest.fixture(scope="module")
def sliced():
    printer = profiles.load_printer("ultimaker2")
    c, r = np.meshgrid(np.arange(60), np.arange(40))
    relief = (0.5 + 0.5 * np.sin(c / 7.0) * np.cos(r / 5.0)).astype(np.float32)
    solid = make_solid(relief, printer, width_mm=15.0, relief_mm=1.0, base_mm=0.6)
    settings = slicer.SliceSettings(layer_mm=0.3, first_layer_mm=0.3, walls=1, infill_percent=10, adhesion="none")
    return slicer.slice_solid(solid, printer, profiles.load_material("pla"), settings)


@pytest.mark.parametrize("flavor", ["usb", "sd"])
def test_gcode_carries_both_thumbnails_that_decode(sliced, flavor):
    text, stats = gcode.render(sliced, flavor)
    lines = text.splitlines()
    assert lines[0] == (";FLAVOR:Marlin" if flavor == "usb" else ";FLAVOR:UltiGCode")  # still first
    assert pgcode.read_job(lines).flavor == lines[0].split(":")[1]
    begins = [line for line in lines if line.startswith("; thumbnail begin")]
    assert [b.split()[3] for b in begins] == ["300x300", "32x32"]
    first = lines.index(begins[0])
    body = lines[first + 1:lines.index("; thumbnail end", first)]
    assert body and all(len(line) <= 2 + thumbnail.LINE_CHARS for line in body)  # short comment lines
    thumbs = thumbnail.read_gcode_thumbnails(text)
    assert set(thumbs) == {(300, 300), (32, 32)}
    big, small = _decode(thumbs[(300, 300)]), _decode(thumbs[(32, 32)])
    assert big.shape == (300, 300, 4) and small.shape == (32, 32, 4)
    # the picture is the sliced relief: its opaque part has the solid's aspect (15 x 10 mm)
    ys, xs = np.nonzero(big[..., 3] > 127)
    assert (xs.max() - xs.min()) / (ys.max() - ys.min()) == pytest.approx(1.5, rel=0.05)
    assert big[..., :3][big[..., 3] > 127].std() > 10  # shaded, not flat
    # no command hides in the thumbnail: the job's commands are those of the file without it
    assert not any("thumbnail" in jl.command or "iVBOR" in jl.command for jl in pgcode.read_job(lines).lines)


def test_a_damaged_thumbnail_block_is_an_error():
    lines = thumbnail.block(b"\x89PNG fake", 32, 32)
    lines[2] = lines[2][:-2]
    with pytest.raises(ValueError, match="header says"):
        thumbnail.read_gcode_thumbnails("\n".join(lines))


def test_3mf_has_its_thumbnail_and_still_loads(tmp_path):
    box = trimesh.creation.box(extents=(30.0, 20.0, 5.0))
    box.apply_translation((15.0, 10.0, 2.5))
    box.vertices[box.vertices[:, 2] > 4.0, 2] += box.vertices[box.vertices[:, 2] > 4.0, 0] / 10.0  # a sloped top
    mesh = Mesh(np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces, dtype=np.int64))
    with OutputSet(tmp_path) as out:
        write_mesh(mesh, out, "r.3mf")
    data = (tmp_path / "r.3mf").read_bytes()
    package = zipfile.ZipFile(io.BytesIO(data))
    png = _decode(package.read("Metadata/thumbnail.png"))
    assert png.shape == (300, 300, 4)
    ys, xs = np.nonzero(png[..., 3] > 127)
    assert (xs.max() - xs.min()) / (ys.max() - ys.min()) == pytest.approx(1.5, rel=0.05)
    rels = package.read("_rels/.rels").decode()
    assert 'Target="/Metadata/thumbnail.png"' in rels and thumbnail.THUMB_REL_TYPE in rels
    assert 'Extension="png"' in package.read("[Content_Types].xml").decode()
    loaded = trimesh.load(io.BytesIO(data), file_type="3mf", force="mesh")
    assert loaded.volume == pytest.approx(mesh.volume_mm3, rel=1e-6)
