"""``bench optics`` stores what ran: each preset's denoiser (nlmeans where OIDN was asked and pyoidn cannot run),
the variant and the renderer's package versions, in its JSON and in its lines."""

from __future__ import annotations

import json
from importlib import metadata

from render.scene import denoise


def version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


def test_bench_optics_stores_the_denoiser_and_variant_that_ran(tmp_path, monkeypatch, capsys):
    from phantom.common.config import resolve_preset
    from render.cli import main
    from render.optics import bench as optics_bench
    from render.optics.phantom import OpticsCase, strip_rig
    from render.optics.report import format_case
    from render.rig import load_rig
    from render.scene.quality import load_quality
    from render.variant import set_variant

    monkeypatch.setattr(denoise, "oidn_available", lambda: False)
    rig = strip_rig(load_rig("cpu"), 64, 12)
    quality = load_quality("draft", spp=8)
    assert quality.denoise == "oidn"
    result = optics_bench.run_case(
        resolve_preset("hand"),
        OpticsCase("hand", 1.0, 3.5),
        rig,
        [quality],
        ref_spp=16,
        ref_rows=4,
        seed=3,
        cache_dir=None,
    )
    preset = result.presets["draft"]
    assert (preset["denoise"], preset["denoise_asked"]) == ("nlmeans", "oidn")
    assert format_case(result)[1].endswith(" | denoised by nlmeans (oidn asked)")
    # the command writes them into its JSON, with the variant that rendered (the cases are the ones above)
    monkeypatch.setattr(optics_bench, "run_optics_bench", lambda *args, **kwargs: [result])
    out = tmp_path / "optics"
    assert main(["bench", "optics", "--scene", "hand", "--size", "tiny", "--quality", "draft", "--out", str(out)]) == 0
    assert f"variant {set_variant().variant}, " in capsys.readouterr().out.splitlines()[0]
    doc = json.loads((out / "optics_bench.json").read_text())
    assert doc["variant"] == set_variant().variant
    assert doc["software"] == {p: version(p) for p in ("mitsuba", "drjit", "pyoidn", "numpy", "trimesh")}
    stored = doc["cases"][0]["presets"]["draft"]
    assert (stored["denoise"], stored["denoise_asked"]) == ("nlmeans", "oidn")
