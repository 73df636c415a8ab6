"""``bench render`` prints what ran (the variant, the denoiser that ran); its reference cache and the optics bench's
are keyed by the variant, the package versions and the render code, so a stale reference is rendered again."""

from __future__ import annotations

import numpy as np
import pytest

from phantom.common.config import resolve_preset
from render import provenance
from render.bench import render as bench_render
from render.cli import main
from render.libllvm import FALLBACK_VARIANT, MONO_VARIANT
from render.rig import load_rig
from render.scene import denoise


def test_bench_render_prints_the_denoiser_that_ran(tmp_path, monkeypatch, capsys):
    """OIDN asked, pyoidn unavailable: the line says nlmeans ran (and oidn was asked), the raw line none."""
    monkeypatch.setattr(bench_render, "CACHE_DIR", tmp_path)
    monkeypatch.setattr(denoise, "oidn_available", lambda: False)

    def flat_reference(phantom, rig, scene_cfg, key):  # the lines, not the reference, are tested
        rng = np.random.default_rng(0)
        crop = key["crop"]
        halves = [np.float32(0.5) + 0.01 * rng.standard_normal((crop[3], crop[2]), np.float32) for _ in range(2)]
        return bench_render.Reference(0.5 * (halves[0] + halves[1]), *halves, spp=key["spp"])

    monkeypatch.setattr(bench_render, "reference_crop", flat_reference)
    args = ["bench", "render", "--scene", "acrylic", "--rig", "tiny", "--quality", "draft", "--spp", "4"]
    assert main([*args, "--crop", "16x8"]) == 0
    lines = capsys.readouterr().out.splitlines()
    from render.variant import set_variant

    assert f" variant {set_variant().variant}, " in lines[0]
    quality = [line for line in lines if line.startswith("  quality draft")]
    assert len(quality) == 2
    assert "filter box denoise nlmeans (oidn asked) slab" in quality[0]
    assert "filter box denoise none     slab" in quality[1]


def _key(variant: str):
    rig = load_rig("tiny")
    crop = bench_render.parse_crop("16x8", rig.width, rig.height)
    return bench_render.reference_key(resolve_preset("acrylic"), rig, 0, crop, 2048, variant)


def test_the_render_reference_key_changes_with_the_variant_a_version_and_the_code(monkeypatch):
    base = bench_render.reference_path(_key(MONO_VARIANT))
    assert base == bench_render.reference_path(_key(MONO_VARIANT))
    assert bench_render.reference_path(_key(FALLBACK_VARIANT)) != base
    real = provenance.installed_version
    monkeypatch.setattr(provenance, "installed_version", lambda p: "0.0.1" if p == "mitsuba" else real(p))
    assert _key(MONO_VARIANT)["mitsuba"] == "0.0.1" and bench_render.reference_path(_key(MONO_VARIANT)) != base
    monkeypatch.setattr(provenance, "installed_version", real)
    monkeypatch.setattr(provenance, "code_digest", lambda *parts: "another render code")
    assert bench_render.reference_path(_key(MONO_VARIANT)) != base


def test_a_stale_render_reference_is_rendered_again(tmp_path, monkeypatch):
    """A cached reference is read while its key holds; another mitsuba version names another file: rendered anew."""
    from phantom.generate import load_phantom_config, make_phantom
    from render.scene.materials import load_scene_render_config
    from render.variant import set_variant

    monkeypatch.setattr(bench_render, "CACHE_DIR", tmp_path)
    rig, variant = load_rig("tiny"), set_variant().variant
    crop = bench_render.parse_crop("16x8", rig.width, rig.height)
    phantom, cfg = make_phantom(load_phantom_config("acrylic"), 0), load_scene_render_config("acrylic")
    key = bench_render.reference_key(resolve_preset("acrylic"), rig, 0, crop, 2048, variant)
    marker = np.full((8, 16), 7.0, np.float32)
    with bench_render.reference_path(key).open("wb") as handle:
        np.savez(handle, image=marker, half_a=marker, half_b=marker, spp=2048)
    cached = bench_render.reference_crop(phantom, rig, cfg, key)
    np.testing.assert_array_equal(cached.image, marker)  # the key holds: read, not rendered
    real = provenance.installed_version
    monkeypatch.setattr(provenance, "installed_version", lambda p: "0.0.1" if p == "drjit" else real(p))
    stale = bench_render.reference_key(resolve_preset("acrylic"), rig, 0, crop, 2048, variant)
    fresh = bench_render.reference_crop(phantom, rig, cfg, stale)
    assert fresh.spp == 2048 and not np.any(fresh.image == 7.0) and fresh.image.shape == (8, 16)
    assert sorted(tmp_path.glob("render_reference_*.npz")) == sorted(
        [bench_render.reference_path(key), bench_render.reference_path(stale)]
    )


def test_the_optics_reference_key_changes_with_the_variant_a_version_and_the_code(monkeypatch):
    from render.optics.bench import reference_cache_key
    from render.optics.phantom import OpticsCase, bench_phantom, scene_for_case, strip_rig
    from render.scene.materials import load_scene_render_config

    path, case = resolve_preset("hand"), OpticsCase("hand", 1.0, 3.5)
    rig = strip_rig(load_rig("cpu"), 64, 12)
    phantom, cfg = bench_phantom(path, case), scene_for_case(load_scene_render_config(path), case)

    def key(variant: str) -> str:
        return reference_cache_key(case, phantom, cfg, rig, crop=(0, 4, 64, 4), spp=16, seed=3, variant=variant)

    base = key(MONO_VARIANT)
    assert len(base) == 16 and key(MONO_VARIANT) == base and key(FALLBACK_VARIANT) != base
    real = provenance.installed_version
    monkeypatch.setattr(provenance, "installed_version", lambda p: "0.0.1" if p == "trimesh" else real(p))
    assert key(MONO_VARIANT) != base
    monkeypatch.setattr(provenance, "installed_version", real)
    assert key(MONO_VARIANT) == base
    monkeypatch.setattr(provenance, "code_digest", lambda *parts: "another render code")
    assert key(MONO_VARIANT) != base


@pytest.mark.parametrize("module", ["render.optics.reference", "render.scene.build", "phantom"])
def test_the_render_code_digest_covers_the_reference_code(module, monkeypatch):
    """Each module the references depend on is in the digest: a change to its code changes the key."""
    base = provenance.code_digest(*provenance.REFERENCE_CODE, "render.optics.reference")
    real = provenance._module_sources

    def changed(name):
        sources = real(name)
        if name == module:
            first = sorted(sources)[0]
            sources[first] += "\nCHANGED = 1\n"
        return sources

    provenance._digest_of.cache_clear()
    monkeypatch.setattr(provenance, "_module_sources", changed)
    try:
        assert provenance.code_digest(*provenance.REFERENCE_CODE, "render.optics.reference") != base
    finally:
        provenance._digest_of.cache_clear()
