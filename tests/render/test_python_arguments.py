"""The library calls a user makes from Python refuse, in one :class:`UserError` line, what the CLI's types refuse.

Each case is a value the command line could never pass (a float seed, a shard of (2, 2), a str count), so the
check has to live in the call itself; none of them may write anything.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from dataset_fakes import fake_sample, make, write_scene

from phantom.common.config import UserError, check_seed, load_toml
from phantom.generate import load_phantom_config, make_phantom, write_phantom
from render.dataset.factory import generate
from render.dataset.spec import DatasetSpec, parse_shard, parse_split
from render.rig import load_rig
from render.sample_worker import render_sample
from render.scene.quality import load_quality

SPEC = {"scene": "acrylic", "rig": "tiny", "quality": "test", "n": 3, "split": (1, 1, 1), "seed": 1}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"n": "3"}, "DatasetSpec: key 'n' = '3' must be an integer"),
        ({"split": "1/1/1"}, "DatasetSpec: key 'split' = '1/1/1' must be a list"),
        ({"split": (1, 1)}, "DatasetSpec: key 'split' = (1, 1) must have 3 elements"),
        ({"seed": 1.5}, "DatasetSpec: key 'seed' = 1.5 must be an integer"),
        ({"rig": None}, "DatasetSpec: key 'rig' = None must be a string"),
        ({"seed": 2**64}, f"seed = {2**64}: allowed: an integer >= 0 and <= {2**63 - 1}"),
        ({"formats": ()}, "formats = (): allowed: one or more of middlebury, kitti, each at most once"),
        ({"formats": ("middlebury", "middlebury")}, "formats = ('middlebury', 'middlebury'): allowed: one or more"),
    ],
)
def test_a_dataset_spec_of_the_wrong_types_is_one_line(change, message) -> None:
    with pytest.raises(UserError, match=re.escape(message)):
        DatasetSpec(**{**SPEC, **change})


def test_a_dataset_spec_takes_paths_and_lists_as_the_cli_gives_text_and_tuples() -> None:
    spec = DatasetSpec(**{**SPEC, "scene": Path("scenes/acrylic.toml"), "split": [1, 1, 1]})
    assert (spec.scene, spec.split) == ("scenes/acrylic.toml", (1, 1, 1))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"threads": -1}, "threads = -1: allowed: None"),
        ({"workers": "1"}, "workers = '1': allowed: an integer >= 1"),
        ({"shard": (2, 2)}, "shard = (2, 2): allowed: None or (i, n) with integers 0 <= i < n"),
        ({"shard": (0, 0)}, "shard = (0, 0)"),
        ({"shard": "0/2"}, "shard = '0/2'"),
        ({"progress": 1}, "progress = 1: allowed: True or False"),
        ({"overwrite": None}, "overwrite = None: allowed: True or False"),
        ({"sample_fn": 5}, "sample_fn = 5: allowed: None (render_sample) or a module-level function"),
    ],
)
def test_generate_refuses_counts_and_flags_the_cli_would_refuse_before_the_folder_is_made(
    tmp_path, options, message
) -> None:
    out = tmp_path / "ds"
    with pytest.raises(UserError, match=re.escape(message)):
        generate(make(write_scene(tmp_path)), out, **{"sample_fn": fake_sample, "progress": False, **options})
    with pytest.raises(UserError, match="spec = {'n': 3}: allowed: a render.dataset.spec.DatasetSpec"):
        generate({"n": 3}, out)
    assert not out.exists()


@pytest.mark.parametrize("seed", [-1, 1.5, "7", None, True, 2**63])
def test_a_seed_outside_the_integers_numpy_takes_is_refused(seed, tmp_path) -> None:
    with pytest.raises(UserError, match=re.escape(f"seed = {seed!r}: allowed: an integer >= 0")):
        check_seed(seed)
    with pytest.raises(UserError, match=re.escape(f"seed = {seed!r}")):
        make_phantom(load_phantom_config("acrylic"), seed)
    with pytest.raises(UserError, match=re.escape(f"seed = {seed!r}")):
        render_sample("acrylic", "tiny", "test", seed, tmp_path / "s")
    assert not (tmp_path / "s").exists()
    assert check_seed(2**63 - 1) == 2**63 - 1


def test_presets_and_configs_of_the_wrong_kind_are_one_line(tmp_path) -> None:
    with pytest.raises(UserError, match=re.escape("rig None: allowed: a rig name or a TOML file's path")):
        load_rig(None)
    with pytest.raises(UserError, match=re.escape("quality 3: allowed: a quality name or a TOML file's path")):
        load_quality(3)
    with pytest.raises(UserError, match=re.escape("preset 3: allowed: a preset name or a TOML file's path")):
        load_phantom_config(3)
    with pytest.raises(UserError, match=re.escape("config = 'acrylic': allowed: a PhantomConfig")):
        make_phantom("acrylic", 1)
    binary = tmp_path / "im0.png"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(UserError, match=re.escape(f"{binary}: not valid TOML (not UTF-8 text")):
        load_toml(binary)
    with pytest.raises(UserError, match=re.escape("threads = 0: allowed: None (all cores) or an integer >= 1")):
        render_sample("acrylic", "tiny", "test", 1, tmp_path / "s", threads=0)
    assert not (tmp_path / "s").exists()


def test_an_output_folder_that_cannot_be_one_is_refused_before_the_phantom_or_the_render(tmp_path) -> None:
    taken = tmp_path / "notes.txt"
    taken.write_text("mine\n")
    sample = tmp_path / "data" / "test" / "00000"
    sample.mkdir(parents=True)
    (sample / "checksums.json").write_text("{}\n")
    config = load_phantom_config("acrylic")
    for out, obstacle in [
        (taken, "exists and is not a folder"),
        (taken / "s", f"{taken} is a regular file, so nothing can be created under it"),
        (sample, "is a sample of a dataset (checksums.json)"),
    ]:
        with pytest.raises(UserError, match=re.escape(f"out_dir {out}: {obstacle}")):
            write_phantom(config, 1, out)
        with pytest.raises(UserError, match=re.escape(f"out_dir {out}: {obstacle}")):
            render_sample("acrylic", "tiny", "test", 1, out)
    assert taken.read_text() == "mine\n"
    assert sorted(p.name for p in sample.iterdir()) == ["checksums.json"]


@pytest.mark.parametrize("value", [None, 7])
def test_a_path_of_the_wrong_type_is_one_line_naming_the_argument(tmp_path, value) -> None:
    """None or a number gave ``Path``'s TypeError (``load_sample(None)``, ``write_preview(d, None)``, ...)."""
    from render.dataset.kitti_export import export_dataset, export_sample
    from render.dataset.preview import write_preview
    from render.dataset.stats import dataset_stats
    from render.dataset.validate import validate_dataset
    from render.formats import load_sample

    data = tmp_path / "ds"
    generate(make(write_scene(tmp_path), n=1, split=(1, 0, 0)), data, sample_fn=fake_sample, progress=False)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    calls = [
        ("sample folder", lambda: load_sample(value)),
        ("dataset folder", lambda: validate_dataset(value)),
        ("dataset folder", lambda: dataset_stats(value)),
        ("out", lambda: write_preview(data, value)),
        ("sample_dir", lambda: export_sample(value, tmp_path / "kitti", 0)),
        ("root", lambda: export_sample(data / "train" / "00000", value, 0)),
        ("dataset_dir", lambda: export_dataset(value)),
    ]
    for name, call in calls:
        with pytest.raises(UserError) as caught:
            call()
        assert str(caught.value).startswith(f"{name} = {value!r}: allowed: "), caught.value
        assert str(caught.value).endswith("(a str or os.PathLike)"), caught.value
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_overwrite_no_keeps_the_dataset_it_was_meant_to_keep(tmp_path) -> None:
    """``overwrite="no"`` is truthy: it removed an existing dataset of another configuration."""
    from phantom.common.config import check_flags

    scene = write_scene(tmp_path)
    out = tmp_path / "ds"
    generate(make(scene, n=1, split=(1, 0, 0)), out, sample_fn=fake_sample, progress=False)
    before = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    for value in ("no", 0, None):  # a NumPy bool is a bool (check_flags takes it, as a config's bool field does)
        with pytest.raises(UserError, match=rf"^overwrite = {re.escape(repr(value))}: allowed: True or False$"):
            generate(make(scene, n=2, split=(2, 0, 0)), out, sample_fn=fake_sample, progress=False, overwrite=value)
    assert {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before
    check_flags({"a": True, "b": False})  # the shared check passes bools


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: parse_split(None), "--split None: allowed: the text TRAIN/VAL/TEST, e.g. '40/4/4'"),
        (lambda: parse_split((1, 0, 1)), "--split (1, 0, 1): allowed: the text TRAIN/VAL/TEST"),
        (lambda: parse_shard(5), "--shard 5: allowed: None or the text I/N with 0 <= I < N, e.g. '0/4'"),
        (lambda: parse_shard((0, 4)), "--shard (0, 4): allowed: None or the text I/N"),
    ],
)
def test_split_and_shard_text_of_the_wrong_type_is_one_line(call, message) -> None:
    """Each gave AttributeError ('NoneType' / 'tuple' / 'int' object has no attribute 'split')."""
    with pytest.raises(UserError) as caught:
        call()
    assert str(caught.value).startswith(message) and "\n" not in str(caught.value), caught.value
    assert (parse_split("1/0/1"), parse_shard("0/4"), parse_shard(None)) == ((1, 0, 1), (0, 4), None)
