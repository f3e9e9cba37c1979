"""Packaging a written layer as ``.usdz``: the package holds its own copies of the files it references.

A layer derived from a ``.usdz`` input refers to that package's textures by
package-relative asset paths (``/in/arm.usdz[textures/skin.png]``), and
``UsdUtils.CreateNewUsdzPackage`` follows such a path by packaging the whole input
package inside the new one, the texture reached as
``0/arm.usdz[textures/skin.png]``. Viewers that do not open nested packages
(and every tool that lists the package) then see a second copy of the input
instead of the texture. So, before packaging, every asset path into a package
and every absolute path to a file is copied into the packaging folder and the
path rewritten to that copy: a package-relative path keeps its path inside the
package (``./textures/skin.png``), an absolute one is named after the file
(``./skin.png``). The paths are anchored (``./``): the packager would move a bare
search-path name such as ``skin.png`` into a folder of its own again. Names
that would collide with other content get the package's or a numbered folder.
Layers (sublayers, references) are left to ``CreateNewUsdzPackage``, which
packages them with their own dependencies.

Every file gets the same time stamp, so the package is the same bytes in every run.
"""

from __future__ import annotations

import glob
import io
import os
import posixpath
import zipfile

from ...errors import Location, OutputError

__all__ = ["localize_assets"]

#: Suffixes of files that USD opens as layers: packaged by CreateNewUsdzPackage with their own dependencies.
_LAYER_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz", ".sdf")


def _refuse_special(asset: str, resolved: str, display: str) -> None:
    """Refuse an asset that is missing or resolves to a FIFO, a device, a socket or a folder (a symlink to one too).

    USD's packager would open and read it: a FIFO blocks forever, a device cannot be mapped, and a missing
    file fails the package with a message naming quatanim's private folder.
    """
    from .stage import _special_file

    if not resolved or not os.path.lexists(resolved.split("[", 1)[0]):
        raise OutputError(f"cannot package {asset}: no such file (a package holds every file its layer names)",
                          Location(path=display))
    kind = _special_file(resolved)
    if kind is not None:
        named = asset if resolved in (asset, asset.split("[", 1)[0]) else f"{asset} ({resolved})"
        raise OutputError(f"cannot package {named}: it is {kind}, not a regular file", Location(path=display))


#: The UDIM tile token in an asset path (``tex.<UDIM>.png`` names tex.1001.png, tex.1002.png, ...).
_UDIM = "<UDIM>"


def _is_tiled(asset: str, display: str) -> bool:
    """Whether `asset` is a UDIM pattern; either way, every file it names must be a regular file.

    Every asset the packager would read is checked, layers and search-path names too (as Ar finds them).
    """
    from pxr import Ar

    if _UDIM in asset:
        _refuse_special_tiles(asset, display)
        return True
    _refuse_special(asset, asset if os.path.isabs(asset) else str(Ar.GetResolver().Resolve(asset)), display)
    return False


def _refuse_special_tiles(asset: str, display: str) -> None:
    """:func:`_refuse_special` for each UDIM tile the pattern `asset` names (none found: left to USD)."""
    from pxr import Ar

    probe = asset.replace(_UDIM, "1001")
    resolved = probe if os.path.isabs(probe) else str(Ar.GetResolver().Resolve(probe))
    if not resolved:
        resolved = str(Ar.GetResolver().CreateIdentifier(probe))
    folder = os.path.dirname(resolved.split("[", 1)[0])
    pattern = glob.escape(os.path.basename(asset)).replace(_UDIM, "[1-9][0-9][0-9][0-9]")
    for tile in sorted(glob.glob(os.path.join(glob.escape(folder), pattern))):
        _refuse_special(tile, tile, display)


def _packaged_bytes(asset: str, display: str) -> tuple[bytes, str]:
    """The bytes of a package-relative `asset` (nested packages too) and its path in the innermost package."""
    from pxr import Ar

    outer, inner = Ar.SplitPackageRelativePathOuter(asset)
    _refuse_special(asset, outer, display)
    try:
        with open(outer, "rb") as handle:
            data = handle.read()
        while True:
            inner_package, rest = Ar.SplitPackageRelativePathOuter(inner)
            name = inner_package if rest else inner
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                data = archive.read(name)
            if not rest:
                return data, inner
            inner = rest
    except (OSError, KeyError, zipfile.BadZipFile) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).strip("'\"")
        raise OutputError(f"cannot copy {asset} into the package: {reason}", Location(path=display)) from None


def _safe_name(path: str) -> str:
    """`path` as a relative path inside the package: normalized, never above it (else its file name)."""
    name = posixpath.normpath(path.replace("\\", "/")).lstrip("/")
    if name in ("", ".") or name.startswith("../") or name == "..":
        name = posixpath.basename(path.replace("\\", "/")) or "asset"
    return name


class _Copies:
    """The files copied into the packaging folder, by name, with their bytes (to share identical copies).

    A name is taken when a file has it, when it is a folder of a file (``tex`` beside ``tex/a.png``), or when
    one of its folders is a file (``tex/a.png`` beside ``tex``): the OS could write neither of the second pair.
    """

    #: Numbered folders tried after the name itself and the package's folder, before giving up.
    numbered = 9_999

    def __init__(self, folder: str, taken: set[str], stamp: float, display: str):
        self.folder, self.stamp, self.display = folder, stamp, display
        self.names: dict[str, bytes] = {}
        self.taken = set(taken)
        self.folders: set[str] = set()

    def _free(self, candidate: str) -> bool:
        if candidate in self.names or candidate in self.taken or candidate in self.folders:
            return False
        parts = candidate.split("/")
        prefixes = ("/".join(parts[:end]) for end in range(1, len(parts)))
        return not any(prefix in self.names or prefix in self.taken for prefix in prefixes)

    def add(self, wanted: str, data: bytes, package: str) -> str:
        """Copy `data` as `wanted` (or under a folder named after `package`, or numbered); the name used.

        Raises
        ------
        OutputError
            Every candidate name is taken, or the copy cannot be written.
        """
        name = _safe_name(wanted)
        candidates = [name, f"{_safe_name(package)}/{name}"] + [f"{n}/{name}" for n in range(1, self.numbered + 1)]
        chosen = None
        for candidate in candidates:
            if self.names.get(candidate) == data:
                return candidate
            if self._free(candidate):
                chosen = candidate
                break
        if chosen is None:  # falling through would overwrite the last candidate's copy
            raise OutputError(f"cannot copy {wanted} into the package: its {len(candidates)} candidate names "
                              f"are all taken", Location(path=self.display))
        target = os.path.join(self.folder, *chosen.split("/"))
        try:
            os.makedirs(os.path.dirname(target), exist_ok=True)
            with open(target, "wb") as handle:
                handle.write(data)
            os.utime(target, (self.stamp, self.stamp))
        except OSError as exc:
            raise OutputError(f"cannot copy {wanted} into the package: {exc.strerror or exc}",
                              Location(path=self.display)) from None
        self.names[chosen] = data
        parts = chosen.split("/")
        self.folders.update("/".join(parts[:end]) for end in range(1, len(parts)))
        return chosen


def localize_assets(layer_path: str, stamp: float, display: str) -> None:
    """Copy what the layer at `layer_path` references in packages or by absolute path beside it, and point there.

    Parameters
    ----------
    layer_path : str
        The layer to package, alone in its (private) folder.
    stamp : float
        The modification time given to every copy and to the layer (seconds since the epoch).
    display : str
        The output path errors name.

    Raises
    ------
    OutputError
        A referenced package or file that cannot be read.
    """
    from pxr import Ar, Sdf, UsdUtils

    folder = os.path.dirname(os.path.abspath(layer_path))
    copies = _Copies(folder, {os.path.basename(layer_path)}, stamp, display)

    def localized(asset: str) -> str:
        if not asset or _is_tiled(asset, display):  # USD's packager takes every tile of a UDIM pattern
            return asset
        if asset.lower().endswith(_LAYER_SUFFIXES):
            return asset
        if Ar.IsPackageRelativePath(asset):
            if Ar.SplitPackageRelativePathInner(asset)[1].lower().endswith(_LAYER_SUFFIXES):
                return asset
            data, inner = _packaged_bytes(asset, display)
            package = os.path.splitext(os.path.basename(Ar.SplitPackageRelativePathOuter(asset)[0]))[0]
            return "./" + copies.add(inner, data, package)
        if os.path.isabs(asset) and os.path.isfile(asset):
            try:
                with open(asset, "rb") as handle:
                    data = handle.read()
            except OSError as exc:
                raise OutputError(f"cannot copy {asset} into the package: {exc.strerror or exc}",
                                  Location(path=display)) from None
            return "./" + copies.add(os.path.basename(asset), data, "files")
        return asset

    layer = Sdf.Layer.FindOrOpen(layer_path)
    UsdUtils.ModifyAssetPaths(layer, localized)
    if copies.names:
        # Exported afresh, not saved over itself: a usdc saved in place keeps its old tables, so the token of
        # every rewritten path (the input's absolute path, say) would stay in the package.
        fresh = os.path.join(folder, ".fresh" + os.path.splitext(layer_path)[1])
        if not layer.Export(fresh):
            raise OutputError("USD could not save the layer to package", Location(path=display))
        os.replace(fresh, layer_path)
        layer.Reload(force=True)  # the registry's layer is the one CreateNewUsdzPackage finds: as on disk
    os.utime(layer_path, (stamp, stamp))
