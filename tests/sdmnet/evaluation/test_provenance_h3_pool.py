"""``sdmnet pool`` pools samples by content (not by name) and each method at one precision and border fill."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import write_ours_dataset, write_ours_sample

from sdmnet.cli import main
from sdmnet.data.pairs import find_pairs
from sdmnet.evaluation.compare import compare
from sdmnet.evaluation.intervals import Bootstrap
from sdmnet.evaluation.pool import pool
from sdmnet.evaluation.pool_checks import read_comparison
from sdmnet.provenance import pair_hash


class Exact:
    """The fixture's exact disparity (a plane), as method ``a``."""

    name = "a"

    def __init__(self) -> None:
        self.config: dict = {}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        yy = np.mgrid[0 : left.shape[0], 0 : left.shape[1]][0]
        return (6.0 + 0.05 * yy).astype(np.float32)


def records(data: Path) -> list[dict]:
    """The test split's PairRecord dicts, hashed here from the files."""
    return [
        {"name": ref.name, "split": "test", "sha256": pair_hash(ref.left, ref.right)}
        for ref in find_pairs(data, "test").pairs
    ]


def edit(cmp: Path, change) -> None:
    path = cmp / "comparison.json"
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


def scored(data: Path, cmp: Path) -> Path:
    """A comparison of method ``a`` on ``data``'s test split whose ``samples`` are the content hashes."""
    compare(data, "test", [Exact()], cmp, boot=Bootstrap(resamples=50))
    edit(cmp, lambda doc: doc.update(samples=records(data)))  # what compare records (the contract), set here
    return cmp


@pytest.fixture
def rerendered(tmp_path: Path) -> tuple[Path, Path]:
    """Two comparisons on test sets of the same names (00000, 00001) whose second pair has other pixels."""
    write_ours_dataset(tmp_path / "d0", (0, 0, 2))
    write_ours_dataset(tmp_path / "d1", (0, 0, 2))
    write_ours_sample(tmp_path / "d1" / "test" / "00001", seed=77)
    return scored(tmp_path / "d0", tmp_path / "c0"), scored(tmp_path / "d1", tmp_path / "c1")


def test_same_names_other_pixels_are_refused(
    rerendered: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    c0, c1 = rerendered
    h0 = records(tmp_path / "d0")
    h1 = records(tmp_path / "d1")
    assert [r["name"] for r in h0] == [r["name"] for r in h1] == ["00000", "00001"]
    assert h0[0] == h1[0] and h0[1]["sha256"] != h1[1]["sha256"]
    out = tmp_path / "out"
    assert main(["pool", str(c0), str(c1), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].endswith(
        f"{c1}: sample 00001 has other pixels (sha256 {h1[1]['sha256'][:12]}) than in {c0} "
        f"(sha256 {h0[1]['sha256'][:12]}); pool comparisons of the same pairs"
    ), err
    assert not out.exists()
    # The same pixels in another folder under the same names pool.
    shutil.copytree(tmp_path / "d0", tmp_path / "d2")
    c2 = scored(tmp_path / "d2", tmp_path / "c2")
    doc = pool([read_comparison(c0), read_comparison(c2)], Bootstrap(resamples=50))
    assert doc["samples"] == ["00000", "00001"]


def test_a_folder_without_content_hashes_is_refused(
    rerendered: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    c0, _ = rerendered
    old = tmp_path / "old"
    shutil.copytree(c0, old)
    edit(old, lambda doc: doc.pop("samples"))
    out = tmp_path / "out"
    assert main(["pool", str(c0), str(old), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(
        f"{old / 'comparison.json'}: no content hashes of its samples ('samples'); it predates them: "
        "rerun sdmnet compare into it"
    ), err
    assert not out.exists()


def config_copies(c0: Path, tmp_path: Path, settings: list[dict]) -> list[Path]:
    """Copies of comparison ``c0``, the k-th with method a's config updated by ``settings[k]``."""
    copies = []
    for k, setting in enumerate(settings):
        copy = tmp_path / f"seed{k}"
        shutil.copytree(c0, copy)
        edit(copy, lambda doc, setting=setting: doc["methods"]["a"]["config"].update(setting))
        copies.append(copy)
    return copies


def refusal(copies: list[Path], out: Path, capsys: pytest.CaptureFixture) -> str:
    """The one error line of ``sdmnet pool`` refusing ``copies``, which writes nothing."""
    assert main(["pool", *map(str, copies), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and not out.exists(), err
    return err[0]


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (
            [{"precision": {"used": "float32"}}, {"precision": {"used": "bfloat16"}}],
            "ran at precision bfloat16, but at precision float32 in {first}; pool runs of one precision",
        ),
        (  # 'row' pooled with 'off' would pass the fill's effect off as a seed difference
            [{"model": {"border_fill": "row"}}, {"model": {"border_fill": "off"}}],
            "ran with border_fill 'off', but with 'row' in {first}; pool runs of one border_fill (--border-fill)",
        ),
        (
            [{"model": {"view_fusion": "mean"}}, {"model": {}}],
            "ran with view_fusion 'off', but with 'mean' in {first}; pool runs of one view_fusion (--view-fusion)",
        ),
    ],
)
def test_a_method_run_another_way_is_refused(
    rerendered: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture, settings: list[dict], message: str
) -> None:
    copies = config_copies(rerendered[0], tmp_path, settings)
    assert refusal(copies, tmp_path / "out", capsys).endswith(
        f"{copies[1]}: method 'a' " + message.format(first=copies[0])
    )


def test_a_missing_precision_is_refused_and_one_precision_pools(
    rerendered: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    copies = config_copies(rerendered[0], tmp_path, [{"precision": {"used": "float32"}}, {}])
    out = tmp_path / "out"
    assert "method 'a' ran at no recorded precision, but at precision float32" in refusal(copies, out, capsys)
    edit(copies[1], lambda doc: doc["methods"]["a"]["config"].update(precision={"used": "float32"}))
    assert main(["pool", *map(str, copies), "--out", str(out)]) == 0
    assert json.loads((out / "pooled.json").read_text())["methods"]["a"]["all"]["mae_px"]["mean"] == pytest.approx(
        0.0, abs=1e-5
    )


def test_a_comparison_that_predates_the_border_fill_pools_as_off(rerendered: tuple[Path, Path], tmp_path: Path) -> None:
    """A model config without ``border_fill`` (a comparison written before the option) filled nothing: 'off'."""
    copies = config_copies(rerendered[0], tmp_path, [{"model": {}}, {"model": {"border_fill": "off"}}])
    assert main(["pool", *map(str, copies), "--out", str(tmp_path / "out")]) == 0
    pooled = json.loads((tmp_path / "out" / "pooled.json").read_text())
    assert pooled["comparisons"] == [str(c) for c in copies]  # both pooled, as runs of one setting
    samples = read_comparison(copies[0]).scores["a"]
    by_hand = np.mean([sample["masks"]["all"]["mae_px"] for sample in samples])  # the two copies score alike
    assert pooled["methods"]["a"]["all"]["mae_px"]["mean"] == pytest.approx(by_hand, rel=1e-9, abs=1e-12)
