"""The dataset factory: seeds, layout, manifest, determinism across runs and workers, resume after a kill,
shards, the Ray backend, and refusals that leave the folder as it was.

Most tests inject ``dataset_fakes.fake_sample``: an analytic two-layer scene whose labels and occlusion masks
are computed by hand, so the factory's bookkeeping is checked against known files without rendering. The
``test_real_*`` tests use the real renderer on the ``tiny`` rig at ``test`` quality.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from dataset_fakes import (
    RENDEZVOUS,
    SCENES,
    current_rule_sample,
    failing_sample,
    fake_sample,
    labels_of,
    make,
    manifest_without_meta,
    old_rule_sample,
    paired_sample,
    real_spec,
    two_layer_labels,
    write_scene,
)

from phantom.common.config import DatasetError, UserError
from render.dataset import factory as dataset
from render.dataset import spec as dataset_spec
from render.dataset.factory import generate
from render.dataset.spec import parse_shard, parse_split, sample_seed
from render.formats import read_pfm
from render.rig import load_rig


@pytest.fixture
def scene(tmp_path) -> str:
    return write_scene(tmp_path)


def test_sample_seeds_come_from_seed_sequence_and_index_only(scene) -> None:
    expected = int(np.random.SeedSequence([3, 7]).generate_state(1, dtype=np.uint32)[0])
    assert sample_seed(3, 7) == expected
    plan = dataset_spec.plan_samples(make(scene, n=6, split=(3, 2, 1)))
    assert [e["split"] for e in plan] == ["train"] * 3 + ["val"] * 2 + ["test"]
    assert [e["path"] for e in plan][2:4] == ["train/00002", "val/00003"]
    assert [e["split_index"] for e in plan] == [0, 1, 2, 0, 1, 0]
    assert [e["seed"] for e in plan] == [sample_seed(3, k) for k in range(6)]
    assert len({e["seed"] for e in plan}) == 6


def test_bad_split_shard_and_preset_are_one_line_errors(tmp_path, scene) -> None:
    with pytest.raises(DatasetError, match=r"--split 3/1/1 adds up to 5, but --n is 4"):
        make(scene, split=(3, 1, 1))
    with pytest.raises(DatasetError, match="TRAIN/VAL/TEST"):
        parse_split("40/4")
    assert parse_split("40/4/4") == (40, 4, 4)
    assert parse_shard("1/3") == (1, 3)
    with pytest.raises(DatasetError, match="out of range"):
        parse_shard("3/3")
    out = tmp_path / "ds"
    with pytest.raises(UserError, match="unknown rig 'nope'"):
        generate(make(scene, rig="nope"), out, sample_fn=fake_sample, progress=False)
    with pytest.raises(UserError, match="unknown quality 'nope'"):
        generate(make(scene, quality="nope"), out, sample_fn=fake_sample, progress=False)
    with pytest.raises(UserError, match="preset not found"):
        generate(make(str(tmp_path / "missing.toml")), out, sample_fn=fake_sample, progress=False)
    # an option that the run would ignore is refused, not dropped
    with pytest.raises(DatasetError, match="--kitti-grey shapes the KITTI export, which only --format kitti writes"):
        make(scene, kitti_grey=True)
    with pytest.raises(UserError, match="--address 'auto' joins a Ray cluster, which only --backend ray uses"):
        generate(make(scene), out, sample_fn=fake_sample, address="auto", progress=False)
    with pytest.raises(UserError, match="--workers 2 sets local worker processes; with --backend ray"):
        generate(make(scene), out, sample_fn=fake_sample, backend="ray", workers=2, progress=False)
    assert not out.exists()


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ("[phantom.vessels]\ndiameter_mm = -3.0\n", "key 'phantom.vessels.diameter_mm' = -3.0 is out of range"),
        ("[materials]\nslab_roughness = 1.5\n", "key 'materials.slab_roughness' = 1.5 is out of range"),
        ("[variation]\nlight_gian = [0.9, 1.1]\n", "unknown key 'variation.light_gian'"),
    ],
)
def test_bad_scene_value_stops_before_the_folder_is_made_and_the_fix_then_runs_there(
    tmp_path, scene, table, expected
) -> None:
    good = Path(scene).read_text()
    Path(scene).write_text(good + table)
    out = tmp_path / "ds"
    with pytest.raises(UserError, match=re.escape(expected)):
        generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert not out.exists()  # no manifest of a config that cannot render, which the fixed run would then refuse
    Path(scene).write_text(good)
    report = generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert (report.kept, report.rendered, report.complete) == (0, 4, True)


def test_a_scene_whose_first_sample_fails_leaves_a_folder_the_fixed_scene_takes_over(tmp_path, caplog) -> None:
    # No key check can tell that vessels do not fit their region; the first real sample finds out, after the
    # manifest is written. Nothing was rendered, so the fixed scene must not be refused as another configuration.
    good = (SCENES / "acrylic.toml").read_text()
    scene = tmp_path / "scene.toml"
    scene.write_text(good.replace("region_x_mm = [-25.0, 75.0]", "region_x_mm = [140.0, 185.0]"))
    out = tmp_path / "ds"
    spec = make(str(scene), n=3, split=(1, 1, 1))
    with pytest.raises(UserError, match=r"cannot place 4 vessels.*region_x_mm \(140.0, 185.0\)"):
        generate(spec, out, progress=False)
    assert (out / "manifest.json").exists()
    scene.write_text(good)
    report = generate(spec, out, sample_fn=fake_sample, progress=False)
    assert (report.kept, report.rendered, report.complete) == (0, 3, True)
    assert "region_x_mm: [140.0, 185.0] there, [-25.0, 75.0] now); starting this one in its place" in caplog.text
    recorded = json.loads((out / "manifest.json").read_text())["config"]["scene"]["resolved"]
    assert recorded["phantom"]["region_x_mm"] == [-25, 75]
    # Once a sample is finished, another configuration is refused again and the folder is left as it is.
    before = labels_of(out), (out / "manifest.json").read_bytes()
    scene.write_text(good.replace("region_x_mm = [-25.0, 75.0]", "region_x_mm = [-20.0, 70.0]"))
    with pytest.raises(DatasetError, match=r"another configuration \(scene.phantom.region_x_mm: \[-25.0, 75.0\]"):
        generate(spec, out, sample_fn=fake_sample, progress=False)
    assert (labels_of(out), (out / "manifest.json").read_bytes()) == before


def test_a_file_where_a_split_folder_goes_stops_the_run_before_any_render(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=fake_sample, progress=False)
    for folder in (out / "test").iterdir():
        for file in folder.iterdir():
            file.unlink()
        folder.rmdir()
    (out / "test").rmdir()
    (out / "test").write_text("notes")
    before = labels_of(out, images=False)
    with pytest.raises(DatasetError, match=r"ds/test: is a file where the dataset keeps a folder"):
        generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert labels_of(out, images=False) == before and (out / "test").read_text() == "notes"
    report = generate(make(scene), out, sample_fn=fake_sample, overwrite=True, progress=False)
    assert report.rendered == 4 and (out / "test").is_dir()


def test_layout_manifest_checksums_and_per_sample_seeds(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    report = generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert report.complete and report.rendered == 4 and report.kept == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "veinstereo-dataset" and manifest["format_version"] == 1
    assert manifest["config"]["seed"] == 3 and manifest["config"]["split"] == {"train": 2, "val": 1, "test": 1}
    tiny = load_rig("tiny")
    assert manifest["config"]["rig"]["resolved"]["width"] == tiny.width
    assert {"python", "numpy", "mitsuba", "veinstereo"} <= set(manifest["software"])
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "test", "train", "val"]
    for k, entry in enumerate(manifest["samples"]):
        assert entry["status"] == "done" and entry["seed"] == sample_seed(3, k)
        folder = out / entry["path"]
        assert sorted([*entry["files"], "checksums.json"]) == sorted(p.name for p in folder.iterdir())
        assert entry["files"]["disp0.pfm"] == hashlib.sha256((folder / "disp0.pfm").read_bytes()).hexdigest()
        own = json.loads((folder / "checksums.json").read_text())  # the sample's own record, the same checksums
        assert own["files"] == entry["files"] and (own["index"], own["seed"]) == (k, entry["seed"])
        expected = two_layer_labels(tiny.width, tiny.height, sample_seed(3, k))["disp0"]
        np.testing.assert_array_equal(read_pfm(folder / "disp0.pfm"), expected.astype(np.float32))


def test_twice_and_with_two_workers_gives_identical_labels_and_manifests(tmp_path, scene, monkeypatch) -> None:
    generate(make(scene), tmp_path / "a", sample_fn=fake_sample, progress=False)
    generate(make(scene), tmp_path / "b", sample_fn=fake_sample, progress=False)
    (tmp_path / "meet").mkdir()
    monkeypatch.setenv(RENDEZVOUS, str(tmp_path / "meet"))  # without it one fast worker may take every job
    report = generate(make(scene), tmp_path / "c", sample_fn=paired_sample, workers=2, progress=False)
    assert len({r["pid"] for r in report.results}) == 2  # two spawned processes did the work
    assert os.getpid() not in {r["pid"] for r in report.results}
    assert (tmp_path / "a" / "manifest.json").read_bytes() == (tmp_path / "b" / "manifest.json").read_bytes()
    assert labels_of(tmp_path / "a") == labels_of(tmp_path / "c")
    assert manifest_without_meta(tmp_path / "a") == manifest_without_meta(tmp_path / "c")


def _run_in_subprocess(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1]), *sys.path]))
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def _generate_until_killed(spec: str, out: Path, sample_fn: str, cwd: Path) -> None:
    """Run ``generate`` of the spec expression ``spec`` in a subprocess whose ``sample_fn`` kills it (SIGKILL)."""
    code = (
        "import dataset_fakes as t; from render.dataset import factory as d\n"
        f"d.generate({spec}, {str(out)!r}, sample_fn=t.{sample_fn}, progress=False)\n"
    )
    proc = _run_in_subprocess(code, cwd)
    assert proc.returncode == -signal.SIGKILL, proc.stderr


def test_killed_run_resumes_to_the_clean_result(tmp_path, scene) -> None:
    clean = tmp_path / "clean"
    generate(make(scene), clean, sample_fn=fake_sample, progress=False)
    out = tmp_path / "killed"
    _generate_until_killed(f"t.make({scene!r})", out, "dying_sample", tmp_path)
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["status"] for e in manifest["samples"]] == ["done", "pending", "pending", "pending"]
    assert [p.name.split(".")[0] for p in (out / ".work").iterdir()] == ["00001"]  # the half-written sample
    report = generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert (report.kept, report.rendered) == (1, 3)
    assert not (out / ".work").exists()
    assert labels_of(out) == labels_of(clean)
    assert manifest_without_meta(out) == manifest_without_meta(clean)


def test_full_disk_stops_with_finished_samples_recorded_then_resumes(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    with pytest.raises(OSError, match="No space left on device"):
        generate(make(scene), out, sample_fn=failing_sample, progress=False)
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["status"] for e in manifest["samples"]] == ["done", "done", "pending", "pending"]
    assert not any((out / ".work").iterdir())  # the half-written sample was cleaned up
    before = labels_of(out)
    report = generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert (report.kept, report.rendered) == (2, 2)
    after = labels_of(out)
    assert {k: v for k, v in after.items() if k in before} == before  # nothing written before was touched
    clean = tmp_path / "clean"
    generate(make(scene), clean, sample_fn=fake_sample, progress=False)
    assert after == labels_of(clean)


def test_changed_config_is_refused_unless_overwrite(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=fake_sample, progress=False)
    before = labels_of(out), (out / "manifest.json").read_bytes()
    with pytest.raises(DatasetError, match=r"another configuration \(seed: 3 there, 4 now\).*--overwrite"):
        generate(make(scene, seed=4), out, sample_fn=fake_sample, progress=False)
    with pytest.raises(DatasetError, match=r"rig.name: 'tiny' there, 'cpu' now"):
        generate(make(scene, rig="cpu"), out, sample_fn=fake_sample, progress=False)
    assert (labels_of(out), (out / "manifest.json").read_bytes()) == before
    report = generate(
        make(scene, seed=4, n=2, split=(2, 0, 0)), out, sample_fn=fake_sample, overwrite=True, progress=False
    )
    assert report.rendered == 2
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "train"]
    assert json.loads((out / "manifest.json").read_text())["config"]["seed"] == 4
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty and holds no manifest.json"):
        generate(make(scene), foreign, sample_fn=fake_sample, overwrite=True, progress=False)
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]


def test_resume_redoes_a_finished_sample_whose_files_changed(tmp_path, scene, caplog) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=fake_sample, progress=False)
    clean = labels_of(out)
    disp = out / "val" / "00002" / "disp0.pfm"
    disp.write_bytes(disp.read_bytes()[:-4] + b"\0\0\0\0")
    (out / "train" / "00001" / "im1.png").unlink()
    report = generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert (report.kept, report.rendered) == (2, 2)
    assert "val/00002/disp0.pfm does not match its checksum" in caplog.text
    assert "train/00001/im1.png is missing" in caplog.text
    assert labels_of(out) == clean


def test_resume_refuses_samples_rendered_with_another_pass_rule(tmp_path, scene) -> None:
    """Finishing a folder whose samples hold other noise draws at the same seeds would mix two draws: refused."""
    out = tmp_path / "old"
    generate(make(scene), out, sample_fn=old_rule_sample, progress=False)
    assert generate(make(scene), out, sample_fn=fake_sample, progress=False).kept == 4  # complete: only verified
    (out / "val" / "00002" / "im1.png").unlink()  # one sample to render again
    before = labels_of(out), (out / "manifest.json").read_bytes()
    with pytest.raises(DatasetError, match=r"train/00000/meta.json: sample 0 .*render.render_seeds.*--overwrite"):
        generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert (labels_of(out), (out / "manifest.json").read_bytes()) == before  # nothing touched
    report = generate(make(scene), out, sample_fn=fake_sample, overwrite=True, progress=False)
    assert (report.kept, report.rendered) == (0, 4)
    # a record of today's rule (32 spp per half: 8 passes of 4) is kept; fake samples carry no record at all
    now = tmp_path / "now"
    generate(make(scene), now, sample_fn=current_rule_sample, progress=False)
    for folder in (now, out):
        (folder / "val" / "00002" / "im1.png").unlink()
        report = generate(make(scene), folder, sample_fn=fake_sample, progress=False)
        assert (report.kept, report.rendered) == (3, 1)


def _sample_files(root: Path) -> dict[str, tuple[int, str]]:
    """(mtime in ns, sha256) of every file inside the sample folders."""
    return {
        p.relative_to(root).as_posix(): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
        for split in ("train", "val", "test")
        for p in sorted((root / split).rglob("*"))
        if p.is_file()
    }


@pytest.mark.parametrize("damage", ["truncated", "garbage", "missing", "entry"])
def test_unreadable_manifest_is_rebuilt_from_the_sample_folders(tmp_path, scene, damage, capsys) -> None:
    from render.cli import main as factory_main

    ref = tmp_path / "ref"
    generate(make(scene), ref, sample_fn=fake_sample, progress=False)
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=fake_sample, progress=False)
    manifest = out / "manifest.json"
    text = manifest.read_bytes()
    if damage == "truncated":
        manifest.write_bytes(text[: len(text) // 2])  # a copy cut short
    elif damage == "garbage":
        manifest.write_bytes(b"\x00\xff not json at all")
    elif damage == "entry":  # whole JSON, but an entry that is no sample's (it stopped validate with a traceback)
        manifest.write_text(json.dumps({**json.loads(text), "samples": [7]}))
    else:
        manifest.unlink()
    damaged_bytes = manifest.read_bytes() if manifest.exists() else b""
    assert factory_main(["validate", str(out)]) == 1
    said = capsys.readouterr().out
    assert "4 sample folders verify against their own checksums.json" in said and "rebuild manifest.json" in said
    # One sample cannot be verified any more: its own record is gone, so it is rendered again.
    (out / "val" / "00002" / "checksums.json").unlink()
    before = _sample_files(out)
    report = generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert (report.kept, report.rendered) == (3, 1) and report.complete
    assert report.recovery["kept"] == ["train/00000", "train/00001", "test/00003"]
    assert report.recovery["rendered_again"] == ["val/00002: no readable checksums.json"]
    after = _sample_files(out)
    finished = [name for name in before if not name.startswith("val/")]
    assert len(finished) == 3 * 14  # three samples of 13 files and their checksums.json, untouched
    assert all(after[name] == before[name] for name in finished)
    # The dataset ends as an uninterrupted run made it; the unreadable manifest is kept beside it.
    extra = {"manifest.json.damaged", "recovery.json"}
    assert {k: v for k, v in labels_of(out).items() if k not in extra} == labels_of(ref)
    assert manifest_without_meta(out) == manifest_without_meta(ref)
    assert (out / "manifest.json.damaged").exists() == (damage != "missing")
    if damage != "missing":
        assert (out / "manifest.json.damaged").read_bytes() == damaged_bytes
    assert factory_main(["validate", str(out)]) == 0
    said = capsys.readouterr().out
    assert "recovered: manifest.json was rebuilt from the sample folders" in said and "3 samples kept" in said
    # A third run has nothing to recover or render.
    again = generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert (again.kept, again.rendered, again.recovery) == (4, 0, None)


def test_recovery_refuses_samples_of_another_configuration(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=fake_sample, progress=False)
    (out / "manifest.json").write_text('{"format": "veinstereo-dat')
    before = _sample_files(out)
    with pytest.raises(DatasetError, match="made with another configuration"):
        generate(make(scene, seed=4), out, sample_fn=fake_sample, progress=False)
    assert _sample_files(out) == before and (out / "manifest.json").exists()


def test_shards_together_make_the_same_dataset_as_one_run(tmp_path, scene) -> None:
    local = tmp_path / "local"
    generate(make(scene, n=5, split=(3, 1, 1)), local, sample_fn=fake_sample, progress=False)
    out = tmp_path / "sharded"
    first = generate(make(scene, n=5, split=(3, 1, 1)), out, sample_fn=fake_sample, shard=(1, 2), progress=False)
    assert sorted(r["index"] for r in first.results) == [1, 3] and not first.complete
    assert not (out / "manifest.json").exists()  # incomplete: only the shard's own manifest
    shard_manifest = json.loads((out / "shards" / "1-of-2.json").read_text())
    assert [e["index"] for e in shard_manifest["samples"]] == [1, 3]
    second = generate(make(scene, n=5, split=(3, 1, 1)), out, sample_fn=fake_sample, shard=(0, 2), progress=False)
    assert sorted(r["index"] for r in second.results) == [0, 2, 4]
    assert second.complete
    assert {k: v for k, v in labels_of(out).items() if not k.startswith("shards/")} == labels_of(local)
    assert manifest_without_meta(out) == manifest_without_meta(local)


def test_a_job_array_wider_than_the_dataset_finishes_it_and_its_idle_jobs_warn(tmp_path, scene, caplog) -> None:
    local = tmp_path / "local"
    generate(make(scene, n=5, split=(3, 1, 1)), local, sample_fn=fake_sample, progress=False)
    out = tmp_path / "array"
    reports = [
        generate(make(scene, n=5, split=(3, 1, 1)), out, sample_fn=fake_sample, shard=(i, 7), progress=False)
        for i in range(7)
    ]
    assert [sorted(r["index"] for r in report.results) for report in reports] == [[0], [1], [2], [3], [4], [], []]
    assert reports[-1].complete
    assert {k: v for k, v in labels_of(out).items() if not k.startswith("shards/")} == labels_of(local)
    idle = [r.getMessage() for r in caplog.records if "holds no sample" in r.getMessage()]
    assert idle == [f"--shard {i}/7 holds no sample of the dataset's 5: nothing to render" for i in (5, 6)]


@pytest.mark.slow
def test_ray_backend_makes_the_same_samples_as_local(tmp_path, scene) -> None:
    ray = pytest.importorskip("ray")
    local = tmp_path / "local"
    generate(make(scene, n=3, split=(3, 0, 0)), local, sample_fn=fake_sample, progress=False)
    ray.init(
        num_cpus=1,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]), *sys.path])}},
    )
    try:
        report = generate(
            make(scene, n=3, split=(3, 0, 0)), tmp_path / "ray", sample_fn=fake_sample, backend="ray", progress=False
        )
        with pytest.raises(OSError, match="No space left on device"):
            generate(make(scene, n=3, split=(3, 0, 0)), tmp_path / "full", sample_fn=failing_sample, backend="ray")
    finally:
        ray.shutdown()
    statuses = [e["status"] for e in json.loads((tmp_path / "full" / "manifest.json").read_text())["samples"]]
    assert statuses[2] == "pending" and not (tmp_path / "full" / "train" / "00002").exists()
    assert not any((tmp_path / "full" / ".work").iterdir())
    assert report.complete and os.getpid() not in {r["pid"] for r in report.results}
    assert labels_of(tmp_path / "ray") == labels_of(local)
    assert manifest_without_meta(tmp_path / "ray") == manifest_without_meta(local)


def test_cli_bad_input_and_unwritable_output_are_one_line_errors(tmp_path, scene, capsys) -> None:
    from render.cli import main

    assert main(["dataset", "--scene", scene, "--rig", "tiny", "--n", "5", "--split", "1/2/1", "--out", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "vein-factory: error: --split 1/2/1 adds up to 5, but --n is 5".replace("adds up to 5", "adds up to 4")
    ]
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    code = main(
        ["dataset", "--scene", scene, "--rig", "tiny", "--quality", "test", "--n", "2", "--out", str(blocker / "ds")]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("vein-factory: error:") and "file/ds" in err[0]
    assert blocker.read_text() == "keep me"
    assert main(["dataset", "--scene", scene, "--rig", "tiny", "--backend", "spark", "--out", "y"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "invalid choice: 'spark'" in err[0]


def test_peak_memory_grows_by_an_allocation_of_known_size(tmp_path) -> None:
    code = (
        "import numpy as np; from render.dataset.job import peak_memory_mib as p\n"
        "a = p(); block = np.ones(400 * 2**20 // 8); print(a, p())\n"
    )
    before, after = map(float, _run_in_subprocess(code, tmp_path).stdout.split())
    assert 395 <= after - before <= 410  # 400 MiB touched in a fresh process (its parent's RSS does not count)


# ------------------------------------------------------------------------------- with the real renderer
@pytest.mark.slow
def test_real_tiny_dataset_is_reproducible_across_runs_and_workers_and_validates(tmp_path) -> None:
    pytest.importorskip("render.sample_worker")
    from render.dataset.validate import validate_dataset

    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate(real_spec(), a, progress=False)
    generate(real_spec(), b, progress=False)
    generate(real_spec(), c, workers=2, progress=False)
    assert labels_of(a) == labels_of(b) == labels_of(c)  # images included: every byte but meta.json's
    assert manifest_without_meta(a) == manifest_without_meta(b) == manifest_without_meta(c)
    report = validate_dataset(a)
    assert report.ok, report.problems
    assert report.vessel_fraction > 0 and 0 <= report.disparity_range[0] < report.disparity_range[1]


@pytest.mark.slow
def test_real_run_killed_after_its_first_sample_resumes_to_the_clean_result(tmp_path) -> None:
    pytest.importorskip("render.sample_worker")
    out = tmp_path / "killed"
    _generate_until_killed("t.real_spec()", out, "dying_real_sample", tmp_path)
    statuses = [e["status"] for e in json.loads((out / "manifest.json").read_text())["samples"]]
    assert statuses == ["done", "pending", "pending"]
    report = generate(real_spec(), out, progress=False)
    assert (report.kept, report.rendered) == (1, 2)
    generate(real_spec(), tmp_path / "clean", progress=False)
    assert labels_of(out) == labels_of(tmp_path / "clean")  # images included
    assert manifest_without_meta(out) == manifest_without_meta(tmp_path / "clean")


def test_ray_missing_is_one_line_that_says_how_to_install(tmp_path, scene, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(
        UserError, match=r"needs Ray, which is not installed; install it with: pip install -e '.\[cluster\]'"
    ):
        generate(make(scene), tmp_path / "ds", sample_fn=fake_sample, backend="ray", progress=False)
    assert not (tmp_path / "ds").exists()
    assert dataset.parallel.threads_per_worker(3, cores=8) == 2 and dataset.parallel.threads_per_worker(4, cores=2) == 1


def test_workers_die_with_a_killed_run(tmp_path, scene) -> None:
    import time

    out = tmp_path / "ds"
    code = (
        "import dataset_fakes as t; from render.dataset import factory as d\n"
        f"d.generate(t.make({scene!r}), {str(out)!r}, sample_fn=t.sleeping_sample, workers=2, progress=False)\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1]), *sys.path]))
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, env=env)
    try:
        deadline = time.time() + 60
        while len(list(out.glob("worker-*.pid"))) < 2 and time.time() < deadline:
            time.sleep(0.1)
        pids = [int(p.stem.split("-")[1]) for p in out.glob("worker-*.pid")]
        assert len(pids) == 2
    finally:
        proc.kill()
        proc.wait()

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return Path(f"/proc/{pid}/stat").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"

    deadline = time.time() + 10
    while any(alive(pid) for pid in pids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(alive(pid) for pid in pids)  # no orphan goes on rendering into the dataset


def test_default_split_keeps_the_papers_shares() -> None:
    from render.cli.dataset import default_split

    assert default_split(48) == (40, 4, 4)  # the paper's simulated set
    assert default_split(1200) == (1000, 100, 100)
    assert default_split(4) == (4, 0, 0) and sum(default_split(7)) == 7
