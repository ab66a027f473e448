"""compute_relief: the fast maps composed against the literal ones; parameters as data."""

import dataclasses

import numpy as np
import pytest

from fab.errors import FabError
from fab.relief.params import ReliefParams
from fab.relief.pipeline import auto_focal_depth, compute_relief, focal_depth_at, normalize_depth
from fab.relief.reference import literal_maps


def small_scene(rows=36, cols=48, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:rows, 0:cols]
    depth = 10.0 + 20.0 * ((xx - cols / 2) ** 2 + (yy - rows / 2) ** 2 < (rows / 3) ** 2) + 0.1 * xx
    photo = 0.5 + 0.3 * np.sin(xx / 2.5) * np.cos(yy / 3.0) + 0.05 * rng.standard_normal((rows, cols))
    return np.clip(photo, 0, 1).astype(np.float32), depth.astype(np.float32)


# sizes for a 48-pixel-wide image: small windows so the literal versions stay quick
SMALL = ReliefParams(window_px=11, photo_window_px=9, bins=64, edge_sigma_px=0.8, dof_mu_px=12.0,
                     coc_max_px=6.0, smooth_sigma_px=0.7, reference_width_px=48)


def test_fast_pipeline_matches_the_literal_one():
    """base/detail within 0.03; final: mean < 0.01, 99th percentile < 0.15 - the DOF blends the two
    layer discs around each pixel's radius where the literal scatter uses one disc, which on this
    noisy photo differs most where the circle's radius is between layers."""
    photo, depth = small_scene()
    for params in (SMALL, dataclasses.replace(SMALL, spread_k=0.0, focal_depth=0.2)):
        fast = compute_relief(photo, depth, params)
        slow = compute_relief(photo, depth, params, maps=literal_maps())
        for name in ("orig", "base", "detail"):
            np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), atol=0.03)
        err = np.abs(fast.final - slow.final)
        assert err.mean() < 0.01 and np.percentile(err, 99) < 0.15, (err.mean(), np.percentile(err, 99))


def test_maps_are_float32_and_final_spans_zero_to_one():
    """D_final lies in [0, 1]; without DOF it spans it (with DOF, by the blend's range: see below)."""
    photo, depth = small_scene()
    maps = compute_relief(photo, depth, SMALL)
    for name in ("orig", "base", "detail", "final"):
        a = getattr(maps, name)
        assert a.dtype == np.float32 and a.shape == photo.shape and np.isfinite(a).all()
    assert maps.final.min() >= 0.0 and maps.final.max() <= 1.0
    sharp = compute_relief(photo, depth, SMALL.replace(dof_mu_px=0.0))
    assert sharp.final.min() == 0.0 and sharp.final.max() == pytest.approx(1.0)
    assert 0.0 <= maps.focal_depth <= 1.0


def test_dof_keeps_the_height_of_in_focus_pixels():
    """The nearest object in focus, the background behind it blurred: the object's pixels (which
    no-leak keeps free of the background) have the same height as with DOF off."""
    photo, depth = small_scene()
    yy, xx = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
    disc = (xx - 24) ** 2 + (yy - 18) ** 2 < 12**2
    depth = np.where(disc, 40.0, 10.0 + 0.2 * xx).astype(np.float32)  # a flat object before a slope
    params = SMALL.replace(focal_depth=1.0)
    blurred = compute_relief(photo, depth, params)
    sharp = compute_relief(photo, depth, params.replace(dof_mu_px=0.0))
    in_focus = blurred.orig >= 0.999
    assert in_focus.sum() > 100
    assert np.abs(blurred.final - sharp.final)[in_focus].max() < 1e-5
    assert np.abs(blurred.final - sharp.final)[~in_focus].max() > 0.01  # while the background blurs


def test_nearer_is_higher():
    photo = np.full((30, 40), 0.5, np.float32)
    depth = np.ones((30, 40), np.float32)
    depth[10:20, 15:25] = 5.0  # a near block
    params = dataclasses.replace(SMALL, beta=0.0, gamma=0.0, spread_k=0.0, dof_mu_px=0.0, reference_width_px=40)
    final = compute_relief(photo, depth, params).final
    assert final[12:18, 17:23].mean() > final[:5].mean() + 0.5


def test_progress_reports_each_stage():
    photo, depth = small_scene()
    seen = []
    compute_relief(photo, depth, SMALL, progress=lambda stage, f=None: seen.append((stage, f)))
    stages = [s for s, _ in seen]
    for stage in ("depth-weighted CLAHE", "detail map", "depth of field"):
        assert stage in stages and (stage, 1.0) in seen


def test_focal_depth_from_a_point_and_auto():
    photo, depth = small_scene()
    d01 = normalize_depth(depth)
    assert focal_depth_at(d01, 24, 18) == pytest.approx(float(np.median(d01[16:21, 22:27])))
    assert focal_depth_at(d01, 0, 0) < 0.2
    assert auto_focal_depth(d01) > 0.8  # the near disc fills the centre
    with pytest.raises(FabError, match="outside"):
        focal_depth_at(d01, 48, 0)


def test_params_round_trip_through_toml(tmp_path):
    params = dataclasses.replace(ReliefParams(), focal_depth=0.42, alpha=1.5, bins=128)
    path = tmp_path / "p.toml"
    path.write_text(params.to_toml())
    assert ReliefParams.load(path) == params
    path.write_text(ReliefParams().to_toml())
    assert ReliefParams.load(path) == ReliefParams()  # focal_depth unset stays unset


def test_describe_covers_every_parameter():
    names = [f.name for f in dataclasses.fields(ReliefParams)]
    described = ReliefParams.describe()
    assert list(described) == names
    assert all(meaning and isinstance(unit, str) for meaning, unit in described.values())


@pytest.mark.parametrize(
    "text,fragment",
    [("alpha = 1.0\nwindw_px = 3\n", "unknown parameter 'windw_px'"), ("spread_k = 2.0\n", "spread_k"),
     ("bins = 'many'\n", "bins"), ("alpha = [1\n", "not valid TOML")],
)
def test_bad_params_files_name_the_file_and_the_key(tmp_path, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(FabError) as err:
        ReliefParams.load(path)
    assert str(path) in str(err.value) and fragment in str(err.value)


def test_spatial_parameters_scale_with_the_image_width():
    p = ReliefParams(window_px=100, reference_width_px=400)
    assert p.px("window_px", 200) == 50 and p.px("window_px", 800) == 200
