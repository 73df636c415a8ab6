"""Helpers of the dataset tests: an analytic fake sample writer with the ``render_sample`` API, and variants
that die, hit a full disk or hang, so the factory's bookkeeping is checked against hand-computed files.

The fake scene is a textured background plane at disparity dB and a nearer rectangle (the "vessel", id 1) at
dF = dB + 2.5 px; labels and occlusion masks are computed here by hand. Worker processes import these
functions by module name, so they live in a module of their own.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np

from phantom.common.files import atomic_write_json
from render.dataset.spec import DatasetSpec
from render.formats import write_calib, write_pfm, write_png
from render.rig import load_rig

SCENES = Path(__file__).resolve().parents[2] / "scenes"


# ----------------------------------------------------------------------------------------- fake sample
def two_layer_labels(width: int, height: int, seed: int) -> dict[str, np.ndarray]:
    """Hand-computed labels of a background plane at disparity dB and a nearer rectangle at dF = dB + 2.5."""
    rng = np.random.default_rng(seed)
    d_bg = float(rng.uniform(1.0, 3.0))
    d_fg = d_bg + 2.5
    a = int(rng.integers(width // 4, width // 2))
    b = a + int(rng.integers(4, width // 4))
    r0, r1 = height // 4, 3 * height // 4
    x = np.arange(width, dtype=np.float64)[None, :].repeat(height, 0)
    rows = np.zeros((height, width), bool)
    rows[r0:r1] = True
    fg0 = rows & (x >= a) & (x < b)
    fg1 = rows & (x + d_fg >= a) & (x + d_fg < b)
    disp0 = np.where(fg0, d_fg, d_bg)
    disp1 = np.where(fg1, d_fg, d_bg)
    xr = x - disp0
    # the right pixel (nearest) a left background pixel falls on sees the rectangle: occluded
    occ0 = ~fg0 & rows & (xr + d_fg >= a) & (xr + d_fg < b)
    mask0 = np.where(xr < 0, 0, np.where(occ0, 128, 255)).astype(np.uint8)
    xl = x + disp1
    occ1 = ~fg1 & rows & (xl >= a) & (xl < b)
    mask1 = np.where(xl > width - 1, 0, np.where(occ1, 128, 255)).astype(np.uint8)
    return {"disp0": disp0, "disp1": disp1, "fg0": fg0, "fg1": fg1, "mask0": mask0, "mask1": mask1}


def texture(u: np.ndarray, rows: np.ndarray, fg: np.ndarray) -> np.ndarray:
    value = 0.5 + 0.3 * np.sin(0.9 * u) * np.cos(0.4 * rows)
    return np.where(fg, 0.4 * value, value)


def fake_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """Write a complete Middlebury-layout sample of the analytic two-layer scene (the render_sample API)."""
    out_dir = Path(out_dir)
    rig_config = load_rig(rig)
    w, h = rig_config.width, rig_config.height
    lab = two_layer_labels(w, h, seed)
    calib = rig_config.calib(vmin=float(lab["disp0"].min()), vmax=float(lab["disp0"].max()))
    x = np.arange(w, dtype=np.float64)[None, :].repeat(h, 0)
    rows = np.arange(h, dtype=np.float64)[:, None].repeat(w, 1)
    im0 = texture(x, rows, lab["fg0"])
    im1 = texture(x + lab["disp1"], rows, lab["fg1"])
    for view, image in ((0, im0), (1, im1)):
        write_png(out_dir / f"im{view}.png", np.rint(image * 255).astype(np.uint8))
        disp = lab[f"disp{view}"]
        write_pfm(out_dir / f"disp{view}.pfm", disp)
        write_pfm(out_dir / f"depth{view}.pfm", calib.depth_from_disparity(disp))
        write_png(out_dir / f"vessel{view}.png", lab[f"fg{view}"].astype(np.uint8))
        write_png(out_dir / f"mask{view}nocc.png", lab[f"mask{view}"])
    write_calib(out_dir / "calib.txt", calib)
    meta = {"seed": seed, "scene": str(scene), "rig": rig, "quality": quality, "threads": threads, "pid": os.getpid()}
    atomic_write_json(out_dir / "meta.json", meta)
    atomic_write_json(out_dir / "phantom.json", {"seed": seed, "vessels": [{"id": 1}]})
    return meta


RENDEZVOUS = "VEINSTEREO_TEST_RENDEZVOUS"


def paired_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """fake_sample that first waits (at most 60 s) until two processes have started a sample.

    The processes meet in the folder that the environment variable ``VEINSTEREO_TEST_RENDEZVOUS`` names (spawned
    workers inherit it). So both of two workers take part even when one starts long before the other: a worker
    that waits holds its job, and the next job goes to the other.
    """
    where = Path(os.environ[RENDEZVOUS])
    (where / str(os.getpid())).touch()
    deadline = time.monotonic() + 60.0
    while len(list(where.iterdir())) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    return fake_sample(scene, rig, quality, seed, out_dir, threads=threads, keep_meshes=keep_meshes)


def dying_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """fake_sample, except that the second sample writes half its files and the process is SIGKILLed."""
    if Path(out_dir).name.startswith("00001."):
        write_png(Path(out_dir) / "im0.png", np.zeros((4, 4), np.uint8))
        os.kill(os.getpid(), signal.SIGKILL)
    return fake_sample(scene, rig, quality, seed, out_dir, threads=threads, keep_meshes=keep_meshes)


def failing_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """fake_sample, except that the third sample hits a full disk."""
    if Path(out_dir).name.startswith("00002."):
        write_png(Path(out_dir) / "im0.png", np.zeros((4, 4), np.uint8))
        raise OSError(28, "No space left on device", str(out_dir))
    return fake_sample(scene, rig, quality, seed, out_dir, threads=threads, keep_meshes=keep_meshes)


def _with_render_record(record: dict, scene, rig, quality, seed, out_dir, threads, keep_meshes) -> dict:
    """fake_sample whose meta.json also carries a real render's pass record, at 64 spp (the ``test`` preset's)."""
    meta = fake_sample(scene, rig, quality, seed, out_dir, threads=threads, keep_meshes=keep_meshes)
    meta.update(quality={"name": quality, "spp": 64}, render={"variant": "llvm_ad_mono", **record})
    atomic_write_json(Path(out_dir) / "meta.json", meta)
    return meta


def old_rule_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """fake_sample recorded like a render from before passes: one call per half view, ``render_seeds``."""
    record = {"render_seeds": [[seed, seed + 1], [seed + 2, seed + 3]]}
    return _with_render_record(record, scene, rig, quality, seed, out_dir, threads, keep_meshes)


def current_rule_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """fake_sample recorded like a render of today's rule, written out by hand: 32 spp per half in 8 passes."""
    rule = "numpy.random.SeedSequence([seed, view, half, pass]).generate_state(1)[0]"
    record = {"render_passes": {"spp_per_pass": 4, "passes_per_half": 8, "seed_rule": rule}}
    return _with_render_record(record, scene, rig, quality, seed, out_dir, threads, keep_meshes)


def labels_of(root: Path, *, images: bool = True) -> dict[str, bytes]:
    """Every file of a dataset except meta.json (timings, threads) and its checksums, the manifest, and if asked the
    images."""
    # checksums.json lists meta.json's sha256, so it differs wherever meta.json does
    skip = {"meta.json", "manifest.json", "checksums.json"} | (set() if images else {"im0.png", "im1.png"})
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name not in skip
    }


def manifest_without_meta(root: Path, *, images: bool = True) -> dict:
    data = json.loads((root / "manifest.json").read_text())
    for entry in data["samples"]:
        for name in ("meta.json", *(() if images else ("im0.png", "im1.png"))):
            entry.get("files", {}).pop(name, None)
    return data


def write_scene(folder: Path) -> str:
    """A scene preset file for the fake renderer (its content is what the manifest records)."""
    path = Path(folder) / "scene.toml"
    path.write_text('[phantom]\nscene = "acrylic"\n')
    return str(path)


def make(scene: str, **changes) -> DatasetSpec:
    base = {"scene": scene, "rig": "tiny", "quality": "test", "n": 4, "split": (2, 1, 1), "seed": 3}
    base.update(changes)
    return DatasetSpec(**base)


def real_spec(**changes) -> DatasetSpec:
    base = {"scene": str(SCENES / "acrylic.toml"), "rig": "tiny", "quality": "test", "n": 3, "split": (1, 1, 1)}
    base.update(changes)
    return DatasetSpec(seed=5, **base)


def dying_real_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """render_sample, except that the process is SIGKILLed once the second sample's files are written."""
    from render.sample_worker import render_sample

    meta = render_sample(scene, rig, quality, seed, out_dir, threads=threads, keep_meshes=keep_meshes)
    if Path(out_dir).name.startswith("00001."):
        os.kill(os.getpid(), signal.SIGKILL)
    return meta


# The real renderer's images are bit-reproducible (render.sample_worker.render_grey: passes of at most 4 spp), so the
# tests with it hold every file but meta.json, images included, to byte identity, as the fake-sample tests do.


def sleeping_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """Writes this worker's pid next to the dataset, then sleeps far longer than the test waits."""
    (Path(out_dir).parents[1] / f"worker-{os.getpid()}.pid").write_text("")
    time.sleep(60)
    return fake_sample(scene, rig, quality, seed, out_dir, threads=threads, keep_meshes=keep_meshes)
