"""A rendered sample records what ran: the variant, the denoiser that ran (nlmeans where OIDN was asked and pyoidn
cannot run), the package versions; the record is rebuilt the same from the facts an older meta.json holds."""

from __future__ import annotations

import json
from importlib import metadata

import pytest

from render import libllvm
from render.provenance import renderer_record, sample_renderer, source_digest
from render.scene import denoise


def version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


def test_the_pair_and_the_sample_say_nlmeans_ran_where_oidn_was_asked_and_cannot_run(tmp_path, monkeypatch):
    from phantom.generate import load_phantom_config, make_phantom
    from render.rig import load_rig
    from render.sample_worker import render_pair, render_sample
    from render.scene.materials import load_scene_render_config
    from render.scene.quality import load_quality

    monkeypatch.setattr(denoise, "oidn_available", lambda: False)
    rig, quality = load_rig("tiny"), load_quality("test", spp=4, denoise="oidn")
    phantom = make_phantom(load_phantom_config("acrylic"), 2)
    pair = render_pair(phantom, rig, load_scene_render_config("acrylic"), quality, 2)
    assert pair.denoiser == "nlmeans"
    # the sample of the test preset (no denoiser): its meta.json records that, with pyoidn unused
    meta = render_sample("acrylic", "tiny", "test", 2, tmp_path / "s")
    variant = libllvm.choose_variant().variant
    expected = {"variant": variant, "denoiser": "none", "mitsuba": version("mitsuba"), "drjit": version("drjit")}
    expected |= {"pyoidn": "unused", "numpy": version("numpy"), "trimesh": version("trimesh")}
    written = json.loads((tmp_path / "s" / "meta.json").read_text())
    assert written["renderer"] == meta["renderer"] == expected
    assert written["render"]["variant"] == variant and written["render"]["denoise"] == "none"
    # a meta.json from before the record: the same record from its render and software entries
    del written["renderer"]
    assert sample_renderer(written) == expected


def test_a_record_counts_pyoidn_only_where_oidn_ran():
    versions = {"mitsuba": "3", "drjit": "1", "pyoidn": "2.5", "numpy": "2", "trimesh": "5"}
    assert renderer_record("llvm_ad_mono", "oidn", versions)["pyoidn"] == "2.5"
    assert renderer_record("llvm_ad_mono", "nlmeans", versions)["pyoidn"] == "unused"
    assert sample_renderer({"seed": 1}) is None  # not a Mitsuba render (e.g. the dataset tests' fake samples)


def test_the_code_digest_changes_with_the_code_not_with_comments_or_docstrings():
    code = "def f(x):\n    return x + 1\n"
    commented = 'def f(x):\n    """Add one."""\n    # one more\n    return x + 1  # here\n'
    assert source_digest({"m.py": code}) == source_digest({"m.py": commented})
    assert source_digest({"m.py": code}) != source_digest({"m.py": code.replace("+ 1", "+ 2")})
    assert source_digest({"m.py": code}) != source_digest({"n.py": code})  # a module moved is other code


@pytest.mark.parametrize("asked", ["none", "nlmeans"])
def test_methods_without_a_fallback_run_as_asked(asked, monkeypatch):
    monkeypatch.setattr(denoise, "oidn_available", lambda: False)
    assert denoise.running_method(asked) == asked and denoise.running_method("oidn") == "nlmeans"
