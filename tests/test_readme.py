"""The README's own examples run: its library example, from the folder the first set-up command
works in, and its report recomposed from anywhere else."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from datasets_synth.render import RotatingSpec, render_rotating

README = Path(__file__).resolve().parents[1] / "README.md"


def _block(marker: str) -> str:
    text = README.read_text()
    m = re.search(re.escape(marker) + r"\s*```python\n(.*?)```", text, re.S)
    assert m, f"README has no python block after {marker}"
    return m.group(1)


def test_the_library_example_runs_and_its_report_recomposes_from_anywhere(tmp_path, monkeypatch):
    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    elsewhere.mkdir()
    render_rotating(work / "example", RotatingSpec(views=4, seed=0))
    monkeypatch.chdir(work)
    exec(compile(_block("<!-- library-example -->"), "README.md", "exec"), {})
    rep = json.loads((work / "example_report.json").read_text())
    assert rep["schema_version"] == 1 and all(Path(i["path"]).is_absolute() for i in rep["images"])
    monkeypatch.chdir(elsewhere)
    import stitcher

    alignment, paths, config = stitcher.from_report(rep)
    assert all(p.exists() for p in paths)
    assert stitcher.compose(paths, alignment, config).size == tuple(rep["size"])


def test_a_report_written_from_arrays_names_them_and_cannot_be_recomposed_silently(tmp_path):
    """Images given as arrays have no path: the report names them (``array k``), and recomposing
    it says which image it cannot find rather than guessing."""
    import imageio.v3 as iio

    import stitcher
    from stitcher.errors import InputError

    render_rotating(tmp_path, RotatingSpec(views=3, seed=1))
    arrays = [iio.imread(f) for f in sorted(tmp_path.glob("*.png"))]
    rep = stitcher.report(stitcher.stitch(arrays))
    assert [i["path"] for i in rep["images"]] == ["array 0", "array 1", "array 2"]
    with pytest.raises(InputError, match="image array . of the report was not found"):
        stitcher.from_report(rep)
