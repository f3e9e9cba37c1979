"""An output that is one of the layers the input stage is composed from is refused, the layer unchanged."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from quatanim.cli import main

pytest.importorskip("pxr")

ANIMATED = """#usda 1.0
def Xform "A" {
    quatf xformOp:orient.timeSamples = { 0: (1, 0, 0, 0), 10: (0, 1, 0, 0) }
    uniform token[] xformOpOrder = ["xformOp:orient"]
}
"""

ROOTS = {
    "sublayer": '#usda 1.0\n(\n    subLayers = [@./inner.usda@]\n)\n',
    "reference": '#usda 1.0\ndef "B" (\n    references = @./inner.usda@</A>\n)\n{\n}\n',
    "payload": '#usda 1.0\ndef "B" (\n    payload = @./inner.usda@</A>\n)\n{\n}\n',
}


@pytest.mark.parametrize("override", [False, True], ids=["flattened copy", "override layer"])
@pytest.mark.parametrize("arc", sorted(ROOTS))
def test_writing_over_a_layer_of_the_input_is_refused(arc, override, tmp_path):
    inner = tmp_path / "inner.usda"
    inner.write_text(ANIMATED)
    root = tmp_path / "root.usda"
    root.write_text(ROOTS[arc])
    result = CliRunner().invoke(main, ["resample", str(root), "-o", str(inner), "--step", "2",
                                       *(["--override"] if override else [])])
    assert result.exit_code == 1, result.output
    assert result.output == (f"quatanim: error: {inner}: the output is a layer that the input root.usda is composed "
                             "from; write somewhere else\n")
    assert inner.read_text() == ANIMATED
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inner.usda", "root.usda"]


def test_a_layer_beside_the_input_that_it_does_not_use_may_be_written(tmp_path):
    (tmp_path / "inner.usda").write_text(ANIMATED)
    root = tmp_path / "root.usda"
    root.write_text(ROOTS["sublayer"])
    out = tmp_path / "other.usda"
    result = CliRunner().invoke(main, ["resample", str(root), "-o", str(out), "--step", "2"])
    assert result.exit_code == 0, result.output
    assert out.exists()
