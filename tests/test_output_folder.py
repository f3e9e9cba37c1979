"""Output paths through a folder that does not exist: refused before any work, as the OS would resolve them."""

import pytest

from helpers import SAMPLES, cli

ARM = SAMPLES / "arm.json"
TOP = SAMPLES / "top.json"


def listing(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.parametrize("command", [["resample", ARM, "--fps", 30], ["reduce", ARM]])
def test_output_through_a_missing_folder_is_refused(tmp_path, monkeypatch, command):
    # os.path.abspath folds `missing/..` away; the OS does not, and the rename would fail after the work
    monkeypatch.chdir(tmp_path)
    result = cli(*command, "-o", "missing/../out.json")
    assert result.exit_code == 1
    assert result.output == "quatanim: error: missing/../out.json: the output folder does not exist\n"
    assert listing(tmp_path) == []


def test_output_through_an_existing_folder_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "there").mkdir()
    result = cli("resample", ARM, "--fps", 30, "-o", "there/../out.json")
    assert result.exit_code == 0, result.output
    assert listing(tmp_path) == ["out.json", "there"]


def test_output_through_a_file_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    result = cli("resample", ARM, "--fps", 30, "-o", "afile/../out.json")
    assert result.exit_code == 1
    assert result.output == "quatanim: error: afile/../out.json: afile/.. goes through a file, not a folder\n"
    assert listing(tmp_path) == ["afile"]


def test_report_through_a_missing_folder_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = cli("resample", ARM, TOP, "--fps", 30, "--output-dir", "out", "--report", "missing/../r.jsonl")
    assert result.exit_code == 1
    assert result.output == "quatanim: error: missing/../r.jsonl: the folder for this file does not exist\n"
    assert listing(tmp_path) == []


def test_batch_output_dir_through_a_missing_folder_is_created_as_mkdir_p_would(tmp_path, monkeypatch):
    # --output-dir is created with its parents, so the path walks as `mkdir -p missing/../out` does
    monkeypatch.chdir(tmp_path)
    result = cli("resample", ARM, TOP, "--fps", 30, "--output-dir", "missing/../out")
    assert result.exit_code == 0, result.output
    assert listing(tmp_path) == ["missing", "out", "out/arm.json", "out/top.json"]


def test_plot_through_a_missing_folder_is_refused(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    result = cli("plot", ARM, "-o", "missing/../p.png")
    assert result.exit_code == 1
    assert result.output == "quatanim: error: missing/../p.png: the output folder does not exist\n"
    assert listing(tmp_path) == []
