"""Determinism, the written files, the command line, and the one-line messages for bad configs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from phantom.common.config import ConfigError, repo_root
from phantom.common.replace_out import RECORD_FILE
from phantom.generate import load_phantom_config, make_phantom
from phantom.model import config_dict
from render.cli import main

SCENES = repo_root() / "scenes"


def arrays(phantom) -> list[np.ndarray]:
    out = [np.asarray(v.mesh.vertices) for v in phantom.vessels] + [v.centerline_mm for v in phantom.vessels]
    for part in (phantom.background, phantom.slab, phantom.tissue):
        if part is not None:
            out.append(np.asarray(part.mesh.vertices))
    if phantom.background is not None:
        out.append(phantom.background.albedo)
    return out


@pytest.mark.parametrize("scene", ["acrylic", "hand"])
def test_same_seed_same_arrays_different_seed_different_phantom(scene: str) -> None:
    config = load_phantom_config(scene)
    first, again, other = make_phantom(config, 5), make_phantom(config, 5), make_phantom(config, 6)
    a, b = arrays(first), arrays(again)
    assert len(a) == len(b)
    assert all(x.dtype == y.dtype and np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert json.dumps(first.to_json()) == json.dumps(again.to_json())
    assert not np.array_equal(first.vessels[0].centerline_mm[:2], other.vessels[0].centerline_mm[:2])
    if scene == "acrylic":
        assert first.background.texture_seed != other.background.texture_seed
        assert not np.array_equal(first.background.albedo, other.background.albedo)
    else:
        assert first.tissue.pose != other.tissue.pose


def test_cli_writes_the_acrylic_files(tmp_path: Path) -> None:
    out = tmp_path / "acrylic7"
    assert main(["phantom", "--scene", str(SCENES / "acrylic.toml"), "--seed", "7", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()} - {RECORD_FILE}
    assert names == {
        "phantom.json",
        "phantom_config.toml",
        "vessels.ply",
        "background.ply",
        "background_albedo.png",
        "slab.ply",
    }
    meta = json.loads((out / "phantom.json").read_text())
    expected = make_phantom(load_phantom_config("acrylic"), 7)
    assert meta["units"] == "mm" and meta["seed"] == 7 and meta["scene"] == "acrylic"
    assert [v["id"] for v in meta["vessels"]] == list(range(1, len(expected.vessels) + 1))
    for written, vessel in zip(meta["vessels"], expected.vessels, strict=True):
        assert written["diameter_mm"] == 3.5
        assert np.array_equal(np.array(written["centerline_mm"]), vessel.centerline_mm)
    slab = meta["slab"]
    assert slab["thickness_mm"] == 0.5 and slab["z_near_mm"] == 400.0 and slab["z_far_mm"] == 400.5
    assert slab["ior"] == 1.484
    assert meta["background"]["texture_seed"] == expected.background.texture_seed
    assert set(meta["background"]["pose"]) >= {"z_mm", "tilt_x_deg", "tilt_y_deg", "curvature_x_per_mm"}
    assert meta["config"] == config_dict(expected.config)

    plate = trimesh.load(out / "slab.ply", process=False)
    assert plate.is_watertight and plate.extents[2] == pytest.approx(0.5)
    assert plate.bounds[0, 2] == pytest.approx(400.0)
    vessels = trimesh.load(out / "vessels.ply", process=False)
    assert len(vessels.vertices) == sum(len(v.mesh.vertices) for v in expected.vessels)
    assert vessels.volume == pytest.approx(sum(v.mesh.volume for v in expected.vessels), rel=1e-5)
    background = trimesh.load(out / "background.ply", process=False)
    assert np.allclose(background.visual.uv, expected.background.mesh.visual.uv, atol=1e-6)
    png = cv2.imread(str(out / "background_albedo.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == expected.background.albedo.shape
    assert np.abs(png / 65535.0 - expected.background.albedo).max() <= 0.5 / 65535 + 1e-6
    # The resolved config beside the output reads back as the same config.
    assert load_phantom_config(out / "phantom_config.toml") == expected.config


def test_cli_writes_the_hand_files_from_a_bare_name(tmp_path: Path, capsys) -> None:
    out = tmp_path / "hand3"
    assert main(["phantom", "--scene", "hand", "--seed", "3", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    written = {"phantom.json", "phantom_config.toml", "vessels.ply", "tissue.ply"}
    assert {p.name for p in out.iterdir()} == {*written, RECORD_FILE}
    meta = json.loads((out / "phantom.json").read_text())
    assert "slab" not in meta and "background" not in meta
    assert meta["tissue"]["thickness_mm"] == 15.0
    assert all(2.0 <= v["diameter_mm"] <= 4.0 for v in meta["vessels"])
    tissue = trimesh.load(out / "tissue.ply", process=False)
    assert tissue.is_watertight
    assert tissue.bounds[0, 2] == pytest.approx(400.0, abs=0.01)  # the skin's nearest point


def write_scene(tmp_path: Path, old: str, new: str, scene: str = "acrylic") -> Path:
    text = (SCENES / f"{scene}.toml").read_text()
    assert old in text
    path = tmp_path / f"bad_{scene}.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "diameter_mm = 3.5 ",
            "diameter_mm = -1 ",
            "key 'phantom.vessels.diameter_mm' = -1.0 is out of range; allowed: > 0.0 and <= 20.0",
        ),
        (
            "count = 4",
            "count = 4\ncolour = 3",
            "unknown key 'phantom.vessels.colour'; allowed keys in [phantom.vessels]",
        ),
        (
            "thickness_mm = 0.5 ",
            "thickness_mm = 0 ",
            "key 'phantom.slab.thickness_mm' = 0.0 is out of range; allowed: > 0.0",
        ),
        ("count = 4", "count = 2.5", "key 'phantom.vessels.count' = 2.5 must be an integer"),
        (
            "length_mm = [45.0, 85.0]",
            "length_mm = [85.0, 45.0]",
            "key 'phantom.vessels.length_mm' = (85.0, 45.0) is not a range",
        ),
        (
            "min_radius_of_curvature_mm = 15.0",
            "min_radius_of_curvature_mm = 3.0",
            "key 'phantom.vessels.min_radius_of_curvature_mm' = 3.0 is out of range; allowed: >= the largest diameter",
        ),
        (
            "depth_mm = [1.0, 3.0]",
            "depth_mm = [0.2, 3.0]",
            "key 'phantom.vessels.depth_mm' = (0.2, 3.0) is out of range",
        ),
        ('scene = "acrylic"', 'scene = "hand"', "key 'phantom.slab' is not allowed in scene 'hand'"),
    ],
)
def test_bad_config_gives_one_line_naming_file_key_value(tmp_path: Path, old: str, new: str, message: str) -> None:
    path = write_scene(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        load_phantom_config(path)
    text = str(info.value)
    assert text.startswith(f"{path}: {message}"), text
    assert "\n" not in text


def test_impossible_layout_fails_fast_with_one_line(tmp_path: Path, capsys) -> None:
    path = write_scene(tmp_path, "count = 4", "count = 30")
    code = main(["phantom", "--scene", str(path), "--seed", "1", "--out", str(tmp_path / "never")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith(f"vein-factory: error: {path}: cannot place 30 vessels") and "\n" not in err
    assert "phantom.vessels.count" in err
    assert not (tmp_path / "never" / "phantom.json").exists()


def test_background_through_the_slab_is_refused(tmp_path: Path) -> None:
    path = write_scene(tmp_path, "z_mm = 410.0", "z_mm = 405.0")
    path.write_text(path.read_text().replace("tilt_x_deg = [-2.0, 2.0]", "tilt_x_deg = [2.0, 2.0]"))
    # 2 degrees over the 165 mm from the pivot (x = 25) to the edge (x = -140) bring it 5.76 mm nearer: z = 399.2.
    assert 405.0 - np.tan(np.radians(2.0)) * 165.0 < 400.5
    with pytest.raises(ConfigError, match=r"background reaches the slab's far face at x = -140.0"):
        make_phantom(load_phantom_config(path), 0)


def test_missing_phantom_table(tmp_path: Path) -> None:
    path = tmp_path / "empty.toml"
    path.write_text("[materials]\nx = 1\n")
    with pytest.raises(ConfigError, match=r"empty.toml: missing table \[phantom\]"):
        load_phantom_config(path)
