"""Names of the files copied into a .usdz package: never a folder of another copy, never overwritten."""

from __future__ import annotations

import pytest

from quatanim.errors import OutputError
from quatanim.io.usd.package import _Copies


def files(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("order", [("tex", "tex/a.png"), ("tex/a.png", "tex")])
def test_a_name_that_is_a_folder_of_another_goes_elsewhere(tmp_path, order):
    copies = _Copies(str(tmp_path), {"out.usdc"}, 0.0, "out.usdz")
    first, second = order
    assert copies.add(first, b"one", "pkg") == first
    assert copies.add(second, b"two", "pkg") == f"pkg/{second}"
    assert files(tmp_path) == {first: b"one", f"pkg/{second}": b"two"}


def test_a_folder_of_the_layer_name_is_taken(tmp_path):
    copies = _Copies(str(tmp_path), {"out.usdc"}, 0.0, "out.usdz")
    assert copies.add("out.usdc/a.png", b"one", "pkg") == "pkg/out.usdc/a.png"


def test_the_same_bytes_share_one_copy(tmp_path):
    copies = _Copies(str(tmp_path), set(), 0.0, "out.usdz")
    assert copies.add("a.png", b"one", "p") == copies.add("a.png", b"one", "q") == "a.png"
    assert copies.add("a.png", b"two", "p") == "p/a.png"
    assert files(tmp_path) == {"a.png": b"one", "p/a.png": b"two"}


def test_no_name_left_is_an_output_error_and_nothing_is_overwritten(tmp_path):
    copies = _Copies(str(tmp_path), set(), 0.0, "out.usdz")
    copies.numbered = 2
    names = [copies.add("a.png", bytes([n]), "p") for n in range(4)]
    assert names == ["a.png", "p/a.png", "1/a.png", "2/a.png"]
    with pytest.raises(OutputError) as caught:
        copies.add("a.png", b"new", "p")
    assert str(caught.value) == "out.usdz: cannot copy a.png into the package: its 4 candidate names are all taken"
    assert files(tmp_path) == {name: bytes([n]) for n, name in enumerate(names)}


def test_the_full_candidate_list_is_ten_thousand_and_one_names(tmp_path):
    taken = {"a.png", "p/a.png"} | {f"{n}/a.png" for n in range(1, 10_000)}  # 1 to 9999
    copies = _Copies(str(tmp_path), taken, 0.0, "out.usdz")
    with pytest.raises(OutputError, match="its 10001 candidate names are all taken"):
        copies.add("a.png", b"x", "p")
    assert files(tmp_path) == {}


def test_a_copy_that_cannot_be_written_is_an_output_error_naming_the_output(tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("")  # the packaging folder is a file: the OS refuses every copy
    copies = _Copies(str(blocker), set(), 0.0, "out.usdz")
    with pytest.raises(OutputError) as caught:
        copies.add("a.png", b"x", "p")
    assert str(caught.value).startswith("out.usdz: cannot copy a.png into the package: ")
