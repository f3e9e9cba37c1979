"""A .usdz output holds its own copies of what its layer references, never the input package itself.

Checked with the zip listing (:mod:`zipfile`) and pxr: the asset paths resolve inside the new package,
``UsdUtils.ComputeAllDependencies`` finds nothing outside it, and the bytes are the input's.
"""

from __future__ import annotations

import zipfile

import pytest

from helpers import cli as run, shared_asset


def asset_values(path):
    """(prim path, attribute, authored asset path, resolved path) of every asset-valued attribute."""
    from pxr import Sdf, Usd

    stage = Usd.Stage.Open(str(path))
    return [(str(prim.GetPath()), attr.GetName(), attr.Get().path, attr.Get().resolvedPath)
            for prim in stage.Traverse() for attr in prim.GetAttributes()
            if attr.GetTypeName() == Sdf.ValueTypeNames.Asset and attr.Get() is not None]


@pytest.mark.parametrize("command", [("resample",), ("reduce", "--quiet")])
def test_a_usdz_input_packaged_again_holds_its_textures_not_itself(tmp_path, command):
    from pxr import Sdf, UsdUtils

    source = shared_asset("InterpolationTest.usdz")
    out = tmp_path / "out.usdz"
    result = run(*command[:1], source, "-o", out, *command[1:])
    assert result.exit_code == 0, result.output
    with zipfile.ZipFile(source) as archive:
        textures = {n: archive.read(n) for n in archive.namelist() if not n.endswith(".usdc")}
    with zipfile.ZipFile(out) as archive:
        names = archive.namelist()
        assert names == ["out.usdc", *sorted(textures)]  # the layer first, as USD requires
        assert all(archive.read(n) == data for n, data in textures.items())
        assert all(info.compress_type == zipfile.ZIP_STORED for info in archive.infolist())
    values = asset_values(out)
    assert values, "the asset has a texture"
    for _, _, authored, resolved in values:
        assert authored.startswith("./") and authored[2:] in textures and resolved == f"{out}[{authored[2:]}]"
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(out)))
    assert [layer.realPath for layer in layers] == [str(out)]
    assert sorted(assets) == [f"{out}[{name}]" for name in sorted(textures)] and not unresolved


def test_usdz_output_is_the_same_bytes_in_every_run(tmp_path):
    source = shared_asset("InterpolationTest.usdz")
    first, second = tmp_path / "a" / "out.usdz", tmp_path / "b" / "out.usdz"
    for out in (first, second):
        out.parent.mkdir()
        assert run("resample", source, "-o", out).exit_code == 0
    assert first.read_bytes() == second.read_bytes()


def test_an_absolute_texture_path_is_copied_into_the_package(tmp_path):
    texture = tmp_path / "textures" / "skin.png"
    texture.parent.mkdir()
    texture.write_bytes(b"\x89PNG not really")
    layer = tmp_path / "in.usda"
    layer.write_text(f"""#usda 1.0
(
    timeCodesPerSecond = 24
)
def Xform "arm"
{{
    float3 xformOp:rotateXYZ.timeSamples = {{ 0: (0, 0, 0), 10: (0, 90, 0) }}
    uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    def Shader "tex"
    {{
        asset inputs:file = @{texture}@
    }}
}}
""")
    out = tmp_path / "out" / "arm.usdz"
    out.parent.mkdir()
    result = run("resample", layer, "-o", out)
    assert result.exit_code == 0, result.output
    with zipfile.ZipFile(out) as archive:
        assert archive.namelist() == ["arm.usdc", "skin.png"]
        assert archive.read("skin.png") == texture.read_bytes()
    assert [v[2:] for v in asset_values(out)] == [("./skin.png", f"{out}[skin.png]")]
