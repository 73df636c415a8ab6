"""A dataset is one renderer: the manifest records the variant, the denoiser that ran and the package versions; a
resume or a worker that would add samples of another record stops with one line and writes nothing; ``validate``
reports the samples whose record differs; ``--overwrite`` leaves no file derived from the old images.

The samples are ``dataset_fakes.fake_sample``'s analytic ones; :func:`recorded_sample` adds the record a real
render writes into ``meta.json``, so the bookkeeping is checked without rendering. The expected records are
written out here from the installed metadata, not by the code under test.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import sys
from importlib import metadata
from pathlib import Path

import pytest
from dataset_fakes import fake_sample, labels_of, make, write_scene

from phantom.common.files import atomic_write_json
from render import libllvm
from render.cli import main
from render.dataset.factory import generate
from render.dataset.renderer import RendererMismatchError
from render.dataset.validate import validate_dataset
from render.scene import denoise

MISSING_LIBLLVM = "/nonexistent/libLLVM-99.so"


@pytest.fixture
def scene(tmp_path) -> str:
    return write_scene(tmp_path)


def version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


def expected_record(variant: str, denoiser: str) -> dict[str, str]:
    """The record by hand: variant, denoiser, then the five packages' versions (pyoidn's only where OIDN ran)."""
    record = {"variant": variant, "denoiser": denoiser}
    for package in ("mitsuba", "drjit", "pyoidn", "numpy", "trimesh"):
        record[package] = version(package) if package != "pyoidn" or denoiser == "oidn" else "unused"
    return record


def here_denoiser() -> str:
    return "oidn" if denoise.oidn_available() else "nlmeans"


def other_variant() -> str:
    return libllvm.FALLBACK_VARIANT if libllvm.choose_variant().variant != libllvm.FALLBACK_VARIANT else "llvm_ad_mono"


def switch_variant(monkeypatch) -> str:
    """Make this process choose the other variant (as another machine would); returns it."""
    other = other_variant()
    monkeypatch.setattr(libllvm, "choose_variant", lambda: libllvm.VariantChoice(other, None, None, "test"))
    return other


def recorded_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """fake_sample whose meta.json records a render the way render_sample does: variant, denoiser, versions."""
    from render.provenance import current_renderer
    from render.scene.quality import load_quality

    meta = fake_sample(scene, rig, quality, seed, out_dir, threads=threads, keep_meshes=keep_meshes)
    meta["renderer"] = current_renderer(load_quality(quality).denoise)
    atomic_write_json(Path(out_dir) / "meta.json", meta)
    return meta


def legacy_sample(scene, rig, quality, seed, out_dir, *, threads=None, keep_meshes=False) -> dict:
    """fake_sample recorded like a render from before renderer records: render.variant, render.denoise, software."""
    from render.sample_worker import pass_record

    meta = fake_sample(scene, rig, quality, seed, out_dir, threads=threads, keep_meshes=keep_meshes)
    meta["quality"] = {"name": quality, "spp": 64}  # and today's pass rule, which a resume checks too
    render = {"variant": libllvm.choose_variant().variant, "denoise": here_denoiser(), "render_passes": pass_record(32)}
    meta["render"] = render
    meta["software"] = {"python": "3.11", **{p: version(p) for p in ("mitsuba", "drjit", "pyoidn", "numpy", "trimesh")}}
    atomic_write_json(Path(out_dir) / "meta.json", meta)
    return meta


def edit_meta(root: Path, path: str, change) -> None:
    """Change a finished sample's meta.json and its checksums (as a folder resumed by another install would be)."""
    folder = root / path
    meta = json.loads((folder / "meta.json").read_text())
    change(meta)
    (folder / "meta.json").write_text(json.dumps(meta))
    digest = hashlib.sha256((folder / "meta.json").read_bytes()).hexdigest()
    own = json.loads((folder / "checksums.json").read_text())
    own["files"]["meta.json"] = digest
    (folder / "checksums.json").write_text(json.dumps(own))
    manifest = json.loads((root / "manifest.json").read_text())
    for entry in manifest["samples"]:
        if entry["path"] == path:
            entry["files"]["meta.json"] = digest
    (root / "manifest.json").write_text(json.dumps(manifest))


def snapshot(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_manifest_and_every_sample_record_the_renderer_that_ran(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    generate(make(scene, quality="draft"), out, sample_fn=recorded_sample, progress=False)
    record = expected_record(libllvm.choose_variant().variant, here_denoiser())
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["renderer"] == record
    assert list(manifest["renderer"]) == ["variant", "denoiser", "mitsuba", "drjit", "pyoidn", "numpy", "trimesh"]
    for entry in manifest["samples"]:
        assert json.loads((out / entry["path"] / "meta.json").read_text())["renderer"] == record
    report = validate_dataset(out)
    assert report.ok, report.problems
    assert "renderer: " + ", ".join(f"{k} {v}" for k, v in record.items()) in report.summary()


def test_a_resume_with_another_denoiser_is_refused_in_one_line_writing_nothing(tmp_path, scene, monkeypatch, capsys):
    if not denoise.oidn_available():
        pytest.skip("pyoidn cannot run here, so the dataset itself is made with nlmeans")
    out = tmp_path / "ds"
    generate(make(scene, quality="draft"), out, sample_fn=recorded_sample, progress=False)
    (out / "val" / "00002" / "im1.png").unlink()  # one sample to render again
    before = snapshot(out)
    monkeypatch.setattr(denoise, "oidn_available", lambda: False)  # pyoidn gone: nlmeans would run
    line = (
        f"{out}/manifest.json: this dataset was rendered by another renderer than this process's "
        "(renderer.denoiser: 'oidn' there, 'nlmeans' now); resuming would mix them: finish it with the install "
        "that began it, use another --out, or --overwrite to render it again"
    )
    with pytest.raises(RendererMismatchError) as caught:
        generate(make(scene, quality="draft"), out, sample_fn=recorded_sample, progress=False)
    assert str(caught.value) == line
    # the command line: the same refusal, before anything renders, as one line and exit code 2
    args = ["dataset", "--scene", scene, "--rig", "tiny", "--quality", "draft", "--n", "4", "--split", "2/1/1"]
    assert main([*args, "--seed", "3", "--out", str(out), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"vein-factory: error: {line}"]
    assert snapshot(out) == before


def test_a_resume_with_another_variant_is_refused(tmp_path, scene, monkeypatch) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=recorded_sample, progress=False)
    (out / "train" / "00000" / "disp0.pfm").unlink()
    before = snapshot(out)
    ran = libllvm.choose_variant().variant
    other = switch_variant(monkeypatch)
    with pytest.raises(RendererMismatchError) as caught:
        generate(make(scene), out, sample_fn=recorded_sample, progress=False)
    assert str(caught.value).splitlines() == [
        f"{out}/manifest.json: this dataset was rendered by another renderer than this process's "
        f"(renderer.variant: {ran!r} there, {other!r} now); resuming would mix them: finish it with the "
        "install that began it, use another --out, or --overwrite to render it again"
    ]
    assert snapshot(out) == before
    # a finished folder is only verified: nothing is added, so nothing is refused
    monkeypatch.undo()
    generate(make(scene), out, sample_fn=recorded_sample, progress=False)
    switch_variant(monkeypatch)
    assert generate(make(scene), out, sample_fn=recorded_sample, progress=False).kept == 4


def test_local_worker_processes_of_another_variant_are_refused(tmp_path, scene, monkeypatch) -> None:
    """Spawned workers pointed at a libLLVM that does not exist fall back to scalar_rgb: each stops before it writes."""
    if libllvm.choose_variant().variant == libllvm.FALLBACK_VARIANT:
        pytest.skip("this machine is on the fallback already: its workers would render the same variant")
    out = tmp_path / "ds"
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", MISSING_LIBLLVM)  # the workers' environment; this process chose already
    with pytest.raises(RendererMismatchError) as caught:
        generate(make(scene), out, sample_fn=fake_sample, workers=2, progress=False)
    message = str(caught.value)
    head, tail = message.split(" pid ")
    assert head == f"{out}/manifest.json: worker {socket.gethostname()}"
    pid, rest = tail.split(" ", 1)
    assert int(pid) != os.getpid()
    assert rest[: len("would render sample ")] == "would render sample "
    assert rest.split(" ", 4)[4] == (
        "with another renderer than the dataset's (renderer.variant: 'llvm_ad_mono' in the dataset, 'scalar_rgb' "
        "here); give every worker the dataset's install, or use another --out"
    )
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json"]  # no sample, no work folder
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["status"] for e in manifest["samples"]] == ["pending"] * 4
    assert manifest["renderer"]["variant"] == "llvm_ad_mono"


@pytest.mark.slow
def test_ray_workers_of_another_variant_are_refused(tmp_path, scene) -> None:
    ray = pytest.importorskip("ray")
    if libllvm.choose_variant().variant == libllvm.FALLBACK_VARIANT:
        pytest.skip("this machine is on the fallback already: its workers would render the same variant")
    path = os.pathsep.join([str(Path(__file__).parents[1]), *sys.path])
    env = {"PYTHONPATH": path, "DRJIT_LIBLLVM_PATH": MISSING_LIBLLVM}
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": env})
    try:
        with pytest.raises(
            RendererMismatchError, match=r"renderer.variant: 'llvm_ad_mono' in the dataset, 'scalar_rgb'"
        ):
            generate(make(scene, n=2, split=(2, 0, 0)), tmp_path / "ray", sample_fn=fake_sample, backend="ray")
    finally:
        ray.shutdown()
    assert sorted(p.name for p in (tmp_path / "ray").iterdir()) == ["manifest.json"]


def test_a_sample_that_records_another_renderer_is_not_put_in_place(tmp_path, scene, monkeypatch) -> None:
    """The worker's own check of what ran: a sample whose meta.json says nlmeans ran in an oidn dataset is dropped."""
    if not denoise.oidn_available():
        pytest.skip("pyoidn cannot run here")
    out = tmp_path / "ds"
    generate(make(scene, quality="draft"), out, sample_fn=recorded_sample, progress=False)
    (out / "val" / "00002" / "im1.png").unlink()
    real = recorded_sample

    def falls_back_while_rendering(*args, **kwargs):
        meta = real(*args, **kwargs)
        meta["renderer"]["denoiser"] = "nlmeans"
        return meta

    with pytest.raises(RendererMismatchError) as caught:
        generate(make(scene, quality="draft"), out, sample_fn=falls_back_while_rendering, progress=False)
    assert str(caught.value) == (
        f"{out}/manifest.json: sample 2 was rendered by another renderer than the dataset's (renderer.denoiser: "
        "'oidn' in the dataset, 'nlmeans' in its meta.json); it was not kept: give every worker the dataset's "
        "install, or use another --out"
    )
    assert not (out / "val" / "00002").exists() and not any((out / ".work").iterdir())


def test_validate_reports_a_sample_whose_record_differs(tmp_path, scene, capsys) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=recorded_sample, progress=False)
    record = expected_record(libllvm.choose_variant().variant, "none")

    def other_numpy(meta):
        meta["renderer"]["numpy"] = "1.0.0"

    edit_meta(out, "val/00002", other_numpy)
    report = validate_dataset(out)
    assert report.problems == [
        f"val/00002/meta.json: rendered by another renderer than the dataset's (renderer.numpy: '1.0.0' here, "
        f"{record['numpy']!r} in manifest.json)"
    ]
    assert main(["validate", str(out)]) == 1
    said = capsys.readouterr().out.splitlines()
    assert said[0] == f"problem: {report.problems[0]}" and said[-1] == "1 problem(s)"


def test_an_old_dataset_takes_its_record_from_its_samples(tmp_path, scene, monkeypatch) -> None:
    """A manifest from before renderer records: the samples' meta.json say what ran; the next run records it."""
    out = tmp_path / "ds"
    generate(make(scene, quality="draft"), out, sample_fn=legacy_sample, progress=False)
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["renderer"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    record = expected_record(libllvm.choose_variant().variant, here_denoiser())
    report = validate_dataset(out)
    assert report.ok, report.problems
    assert (
        "manifest.json records no renderer (made before renderer records): samples compared with " in report.summary()
    )

    def nlmeans(meta):
        meta["render"]["denoise"] = "nlmeans" if meta["render"]["denoise"] == "oidn" else "oidn"

    edit_meta(out, "test/00003", nlmeans)
    other = "nlmeans" if here_denoiser() == "oidn" else "oidn"
    assert validate_dataset(out).problems == [
        f"test/00003/meta.json: rendered by another renderer than the dataset's (renderer.denoiser: {other!r} here, "
        f"{here_denoiser()!r} in train/00000/meta.json)"
    ]
    # a resume refuses to add to a folder that mixes renderers already, naming the odd sample
    (out / "val" / "00002" / "im1.png").unlink()
    before = snapshot(out)
    with pytest.raises(RendererMismatchError) as caught:
        generate(make(scene, quality="draft"), out, sample_fn=legacy_sample, progress=False)
    assert str(caught.value) == (
        f"{out}/test/00003/meta.json: sample 3 was rendered by another renderer (renderer.denoiser: "
        f"{here_denoiser()!r} in {out}/train/00000/meta.json, {other!r} here), so this folder mixes renderers "
        "already; `vein-factory validate` lists the samples, --overwrite renders it again"
    )
    assert snapshot(out) == before
    # the odd sample put right: the resume goes on and the manifest now records what the samples say
    edit_meta(out, "test/00003", nlmeans)
    report = generate(make(scene, quality="draft"), out, sample_fn=legacy_sample, progress=False)
    assert (report.kept, report.rendered) == (3, 1)
    assert json.loads((out / "manifest.json").read_text())["renderer"] == record


def test_overwrite_removes_stored_sgbm_parameters_and_a_resume_keeps_them(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=fake_sample, progress=False)
    stored = out / "sgbm_params.json"
    stored.write_text('{"params": {"num_disparities": 16}}')
    assert generate(make(scene), out, sample_fn=fake_sample, progress=False).kept == 4
    assert stored.exists()  # the same images: whether they still fit is the SGBM tuner's content check
    # a lost manifest is still rebuilt from the sample folders with the parameters beside them
    (out / "manifest.json").unlink()
    assert generate(make(scene), out, sample_fn=fake_sample, progress=False).kept == 4
    assert stored.exists()
    generate(make(scene, seed=4), out, sample_fn=fake_sample, overwrite=True, progress=False)
    assert not stored.exists()
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "test", "train", "val"]
    fresh = tmp_path / "fresh"
    generate(make(scene, seed=4), fresh, sample_fn=fake_sample, progress=False)
    assert labels_of(out) == labels_of(fresh)


def test_shards_of_another_renderer_are_refused(tmp_path, scene, monkeypatch) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=recorded_sample, shard=(1, 2), progress=False)
    ran = libllvm.choose_variant().variant
    other = switch_variant(monkeypatch)
    before = snapshot(out)
    with pytest.raises(RendererMismatchError) as caught:
        generate(make(scene), out, sample_fn=recorded_sample, shard=(0, 2), progress=False)
    assert str(caught.value) == (
        f"{out}/shards/1-of-2.json: this dataset was rendered by another renderer than this process's "
        f"(renderer.variant: {ran!r} there, {other!r} now); resuming would mix them: finish it with the "
        "install that began it, use another --out, or --overwrite to render it again"
    )
    assert snapshot(out) == before


def test_shard_progress_files_of_different_renderers_are_refused(tmp_path, scene) -> None:
    """Shards begun at once each record their own renderer; where two disagree, the next job stops."""
    out = tmp_path / "ds"
    for i in (0, 1):
        generate(make(scene, n=6, split=(4, 1, 1)), out, sample_fn=recorded_sample, shard=(i, 3), progress=False)
    progress = json.loads((out / "shards" / "1-of-3.json").read_text())
    numpy_there = progress["renderer"]["numpy"]
    progress["renderer"]["numpy"] = "1.0.0"
    (out / "shards" / "1-of-3.json").write_text(json.dumps(progress))
    before = snapshot(out)
    with pytest.raises(RendererMismatchError) as caught:
        generate(make(scene, n=6, split=(4, 1, 1)), out, sample_fn=recorded_sample, shard=(2, 3), progress=False)
    assert str(caught.value) == (
        f"{out}/shards/1-of-3.json: this shard was rendered by another renderer than {out}/shards/0-of-3.json "
        f"(renderer.numpy: {numpy_there!r} in 0-of-3.json, '1.0.0' in 1-of-3.json); the folder would mix renderers: "
        "render the shards with one install, or --overwrite to render it again"
    )
    assert snapshot(out) == before and not (out / "manifest.json").exists()
