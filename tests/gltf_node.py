"""glTF-Validator and three.js, installed on demand into a cache folder, for the glTF tests."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

NODE_DIR = Path.home() / ".cache" / "quatanim-tests" / "gltf-node"
JS = Path(__file__).resolve().parent / "js"


@pytest.fixture(scope="session")
def node_tools() -> Path:
    """gltf-validator and three installed into a cache folder, with the scripts beside them."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are needed for the validator and three.js checks")
    NODE_DIR.mkdir(parents=True, exist_ok=True)
    modules = NODE_DIR / "node_modules"
    if not ((modules / "gltf-validator").is_dir() and (modules / "three").is_dir()):
        result = subprocess.run(
            ["npm", "install", "--prefix", str(NODE_DIR), "--no-audit", "--no-fund", "gltf-validator", "three"],
            capture_output=True, text=True, timeout=300, check=False,
        )
        if result.returncode != 0:
            pytest.skip(f"npm install failed (offline?): {result.stderr.strip()[-300:]}")
    for script in JS.glob("*.mjs"):
        shutil.copyfile(script, NODE_DIR / script.name)  # ES modules resolve packages from their own folder
    return NODE_DIR


def validate(tools: Path, path: Path) -> dict:
    result = subprocess.run(["node", "validate.mjs", str(path)], cwd=tools, capture_output=True, text=True,
                            timeout=120, check=True)
    return json.loads(result.stdout)["issues"]


def issue_codes(report: dict) -> set[tuple[str, int]]:
    """Errors and warnings (severity 0 and 1) by code."""
    return {(m["code"], m["severity"]) for m in report["messages"] if m["severity"] <= 1}


def three_sample(tools: Path, path: Path, times: dict[int, np.ndarray], tmp_path: Path) -> dict:
    spec = tmp_path / "times.json"
    spec.write_text(json.dumps({str(k): [float(t) for t in v] for k, v in times.items()}))
    result = subprocess.run(["node", "three_sample.mjs", str(path), str(spec)], cwd=tools, capture_output=True,
                            text=True, timeout=120, check=True)
    return json.loads(result.stdout)
