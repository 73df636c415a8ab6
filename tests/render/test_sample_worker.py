"""``vein-factory render`` writes a complete Middlebury sample; bad input fails with one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from render.cli import main
from render.formats import load_sample, read_pfm
from render.rig import load_rig
from render.sample_worker import SEED_RULE, RenderError, check_field_of_view

SEED = 2


def render_args(out) -> list[str]:
    """``vein-factory render`` of the tiny acrylic sample at test quality into ``out``."""
    return [
        "render",
        "--scene",
        "acrylic",
        "--rig",
        "tiny",
        "--quality",
        "test",
        "--seed",
        str(SEED),
        "--out",
        str(out),
    ]


def test_render_cli_writes_a_complete_sample(tmp_path, capsys):
    import cv2

    out = tmp_path / "s"
    code = main([*render_args(out), "--keep-meshes"])
    assert code == 0
    names = {
        "im0.png",
        "im1.png",
        "disp0.pfm",
        "disp1.pfm",
        "depth0.pfm",
        "depth1.pfm",
        "vessel0.png",
        "vessel1.png",
        "mask0nocc.png",
        "mask1nocc.png",
        "calib.txt",
        "meta.json",
        "phantom.json",
        "vessels.ply",
        "background.ply",
        "slab.ply",
    }
    assert names <= {p.name for p in out.iterdir()}
    sample = load_sample(out)
    rig = load_rig("tiny")
    assert sample.im0.shape == (rig.height, rig.width) and sample.disp0.shape == (rig.height, rig.width)
    assert cv2.imread(str(out / "im0.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    # OpenCV reads the PFM as we do (Middlebury: bottom-to-top rows).
    np.testing.assert_array_equal(cv2.imread(str(out / "disp0.pfm"), cv2.IMREAD_UNCHANGED), read_pfm(out / "disp0.pfm"))
    finite = np.concatenate([d[np.isfinite(d)] for d in (sample.disp0, sample.disp1)])
    assert sample.calib.vmin == pytest.approx(finite.min(), abs=1e-5)
    assert sample.calib.vmax == pytest.approx(finite.max(), abs=1e-5)
    # The plate bends rays slightly out of the epipolar plane: calib's dyavg/dymax carry that offset.
    dyavg, dymax = sample.meta["labels"]["dy_mean_max_px"]
    assert 0 < sample.calib.dyavg <= sample.calib.dymax < 0.01
    assert (sample.calib.dyavg, sample.calib.dymax) == pytest.approx((dyavg, dymax), abs=1e-6)
    # Behind the plate the disparity is that of the true depth Z plus a refraction shift: paraxially the plate
    # brings a point s = t (1 - 1/n) closer, so d - f b / Z = f b (1 / (Z - s) - 1 / Z), about 0.007 px here.
    # Off-axis rays cross the plate obliquely and shift a little more (under 0.001 px on this rig).
    finite0 = np.isfinite(sample.disp0)
    shift = sample.disp0[finite0] - sample.calib.disparity_from_depth(sample.depth0)[finite0]
    plate = json.loads((out / "phantom.json").read_text())["slab"]
    depth = sample.depth0[finite0].astype(np.float64)
    s_mm = plate["thickness_mm"] * (1.0 - 1.0 / plate["ior"])
    paraxial = rig.focal_px * rig.baseline_mm * (1.0 / (depth - s_mm) - 1.0 / depth)
    assert paraxial.min() > 0.005  # the effect checked is this large ...
    np.testing.assert_allclose(shift, paraxial, atol=0.0015)  # ... and the tolerance well below it
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == SEED and meta["render"]["bit_depth"] == 16 and meta["quality"]["name"] == "test"
    # test preset: 64 spp, so each half view is 32 spp in 8 passes of 4 (render.sample_worker.pass_plan)
    assert meta["render"]["render_passes"] == {"spp_per_pass": 4, "passes_per_half": 8, "seed_rule": SEED_RULE}
    assert json.loads((out / "phantom.json").read_text())["slab"]["ior"] == pytest.approx(1.484)
    # vessels darker than the background in both rendered views
    for im, ids in ((sample.im0, sample.vessel0), (sample.im1, sample.vessel1)):
        assert im[ids > 0].mean() < 0.8 * im[ids == 0].mean()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--rig", "nosuchrig"], "unknown rig 'nosuchrig'"),
        (["--quality", "ultra"], "unknown quality 'ultra'"),
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, args, needle):
    base = render_args(tmp_path / "x")
    for flag_at in range(0, len(args), 2):
        base[base.index(args[flag_at]) + 1] = args[flag_at + 1]
    assert main(base) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_phantom_outside_the_field_of_view_is_refused():
    from phantom.generate import load_phantom_config, make_phantom

    phantom = make_phantom(load_phantom_config("acrylic"), SEED)
    for vessel in phantom.vessels:
        vessel.mesh = vessel.mesh.copy()
        vessel.mesh.apply_translation([0.0, 500.0, 0.0])
    with pytest.raises(RenderError, match="outside the field of view"):
        check_field_of_view(phantom, load_rig("tiny"))
