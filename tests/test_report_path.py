"""`--report` never replaces an input or an output: refused before any work, with the files left as they were."""

import os

import pytest

from helpers import SAMPLES, cli

ARM = SAMPLES / "arm.json"
TOP = SAMPLES / "top.json"


def snapshot(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def shots(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "in").mkdir()
    for sample in (ARM, TOP):
        (tmp_path / "in" / sample.name).write_bytes(sample.read_bytes())
    return [os.path.join("in", sample.name) for sample in (ARM, TOP)]


def refused(tmp_path, args, message):
    before = snapshot(tmp_path)
    result = cli(*args)
    assert result.exit_code == 1
    assert result.output == f"quatanim: error: {message}\n"
    assert snapshot(tmp_path) == before


def test_a_single_reduce_report_that_is_the_input_is_refused(tmp_path, shots):
    refused(tmp_path, ["reduce", shots[0], "-o", "keys.json", "--report", shots[0], "--quiet"],
            f"{shots[0]}: the report would replace the input {shots[0]}; write it somewhere else")


def test_a_single_reduce_report_that_is_the_output_is_refused(tmp_path, shots):
    refused(tmp_path, ["reduce", shots[0], "-o", "keys.json", "--report", "./keys.json", "--quiet"],
            "./keys.json: the report would replace the output keys.json; write it somewhere else")


@pytest.mark.parametrize("command", ["resample", "reduce"])
def test_a_batch_report_that_is_an_input_is_refused(tmp_path, shots, command):
    refused(tmp_path, [command, *shots, "--output-dir", "out", "--report", shots[1], "--quiet"],
            f"{shots[1]}: the report would replace the input {shots[1]}; write it somewhere else")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["resample", "reduce"])
def test_a_batch_report_that_is_an_output_is_refused(tmp_path, shots, command):
    # The outputs do not exist yet: the report would be replaced by one, or replace it.
    refused(tmp_path, [command, *shots, "--output-dir", "out", "--report", "out/top.json", "--quiet"],
            f"out/top.json: the report would replace the output {os.path.join('out', 'top.json')}; "
            "write it somewhere else")


def test_a_report_through_a_link_to_an_input_is_refused(tmp_path, shots):
    os.symlink(os.path.abspath(shots[0]), "link.jsonl")
    refused(tmp_path, ["resample", *shots, "--output-dir", "out", "--report", "link.jsonl", "--quiet"],
            f"link.jsonl: the report would replace the input {shots[0]}; write it somewhere else")


def test_a_report_that_is_a_hard_link_of_an_input_is_refused(tmp_path, shots):
    os.link(shots[0], "hard.jsonl")
    refused(tmp_path, ["resample", *shots, "--output-dir", "out", "--report", "hard.jsonl", "--quiet"],
            f"hard.jsonl: the report would replace the input {shots[0]}; write it somewhere else")


def test_a_batch_report_in_the_output_folder_it_creates_is_written(tmp_path, shots):
    result = cli("resample", *shots, "--fps", 30, "--output-dir", "out", "--report", "out/report.jsonl", "--quiet")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["arm.json", "report.jsonl", "top.json"]
    assert len((tmp_path / "out" / "report.jsonl").read_text().splitlines()) == 2


def test_a_report_that_is_a_buffer_the_gltf_input_uses_is_refused(tmp_path, monkeypatch):
    import shutil

    from helpers import shared_asset

    monkeypatch.chdir(tmp_path)
    shutil.copytree(shared_asset("gltf", "AnimatedMorphCube"), tmp_path / "amc")
    source = os.path.join("amc", "AnimatedMorphCube.gltf")
    buffer = os.path.join("amc", "AnimatedMorphCube.bin")
    refused(tmp_path, ["resample", source, "--output-dir", "out", "--fps", 30, "--report", buffer, "--quiet"],
            f"{buffer}: the report would replace {tmp_path / buffer}, which the input {source} uses; write it "
            "somewhere else")
    assert not (tmp_path / "out").exists()
