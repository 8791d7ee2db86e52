"""The fur type set (thesis ch. 4.2.1) and its file, ``.fts``.

A type set is what FurMak makes from (density, thickness, curliness): a stack of shell
maps, a fin map, their normal maps, and two floats (density for the shadowing, weight
for the dynamics). The file is a zip of PNG layers plus ``manifest.json``; the layout is
documented in ``docs/typeset-format.md``. Writing is byte-deterministic (fixed
timestamps, sorted members, fixed PNG settings) and atomic (via :mod:`furfit._io`);
reading validates everything and raises :class:`~furfit.CorruptFile` or
:class:`~furfit.UnsupportedVersion` naming the file and the problem.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np
from jaxtyping import UInt8

from .._errors import CorruptFile, FurfitError, InvalidInput, UnsupportedVersion, _short, check_limit
from .._io import read_bytes, write_bytes_atomic
from ._params import FurParams, GeneratorSettings

FORMAT = "furfit-typeset"
#: The current format version: 2 adds the coat's colour layers (``colours/NN.png``,
#: ``fin_colours.png``) and ``settings['coat']``.
VERSION = 2
#: A type set without a coat (the thesis's) is written as version 1, byte for byte as
#: before coats existed, so older furfit reads it; both versions load.
THESIS_VERSION = 1
SUPPORTED_VERSIONS = (THESIS_VERSION, VERSION)

#: Bounds a file must respect before furfit decodes it (zip-bomb and memory guards; the
#: whole file is bounded by furfit._io's ``file_bytes`` limit).
MAX_MANIFEST_BYTES = 1 << 20
MAX_SHELLS, MAX_SIZE, MAX_FIN_HEIGHT = 256, 4096, 4096

_PNG_LEVEL = 6  # zlib level of every PNG layer: fixed so that files are byte-identical
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # the zip epoch: no wall-clock time in the file

#: The manifest keys every version-1 file has, and their JSON types.
_MANIFEST_KEYS = {
    "format": str,
    "version": int,
    "furfit_version": str,
    "params": dict,
    "seed": (int, type(None)),
    "key_data": list,
    "settings": dict,
    "hairs_requested": int,
    "hairs_placed": int,
    "hairs_dropped": int,
    "density": float,
    "weight": float,
    "coverage": float,
    "placement": str,
    "layers": dict,
    "channels": dict,
}

CHANNELS = {
    "shells": ["variance", "dominance", "alpha"],
    "fin": ["variance", "dominance", "alpha"],
    "normals": "hair direction n encoded round((n + 1) / 2 * 255); x along u, y along v, z away from the skin",
    "fin_normals": "as normals, in the shells' frame (x along shell u, y along shell v, z away from the skin)",
}
#: The channels a coat (version 2) adds.
COAT_CHANNELS = {
    "colours": "hair colour RGB (before lighting) of the texel's hair at the shell's height; replaces the variance multiplier",
    "fin_colours": "as colours, for the fin map's rows",
}


def layer_names(shells: int, *, colours: bool = False) -> dict[str, list[str] | str]:
    """The zip member of every layer of a type set with ``shells`` shells (and, with
    ``colours``, a coat's colour layers)."""
    names = {
        "shells": [f"shells/{index:02d}.png" for index in range(shells)],
        "normals": [f"normals/{index:02d}.png" for index in range(shells)],
        "fin": "fin.png",
        "fin_normals": "fin_normals.png",
    }
    if colours:
        names |= {"colours": [f"colours/{index:02d}.png" for index in range(shells)], "fin_colours": "fin_colours.png"}
    return names


@dataclasses.dataclass(frozen=True, eq=False)
class TypeSet:
    """A fur type set (numpy, uint8; see docs/ARCHITECTURE.md and docs/typeset-format.md).

    ``shells`` and ``fin`` channels are (variance, dominance, alpha); row y of a shell is
    texel v, row 0 of the fin is at the skin. ``normals`` / ``fin_normals`` hold the hair
    direction n as round((n + 1)/2·255), x along u, y along v, z away from the skin.
    ``colours`` / ``fin_colours`` (a coat's, else None): the RGB hair colour of each
    texel before lighting, which the renderers use instead of the variance multiplier.
    """

    shells: UInt8[np.ndarray, "S H W 3"]
    normals: UInt8[np.ndarray, "S H W 3"]
    fin: UInt8[np.ndarray, "FH W 3"]
    fin_normals: UInt8[np.ndarray, "FH W 3"]
    manifest: dict
    colours: UInt8[np.ndarray, "S H W 3"] | None = None
    fin_colours: UInt8[np.ndarray, "FH W 3"] | None = None

    @property
    def params(self) -> FurParams:
        """The (density, thickness, curliness) the type set was generated from."""
        return FurParams(**self.manifest["params"])

    @property
    def settings(self) -> GeneratorSettings:
        return _settings_from_json(self.manifest["settings"])

    @property
    def density(self) -> float:
        """The thesis's density float (eq. 3.4's d): the density parameter itself."""
        return float(self.manifest["density"])

    @property
    def weight(self) -> float:
        """The thesis's weight float for the dynamics (eq. 3.7): the hair volume
        fraction of the fur layer (see :func:`furfit.model.generate_typeset`)."""
        return float(self.manifest["weight"])


def _settings_from_json(data: dict) -> GeneratorSettings:
    names = {field.name for field in dataclasses.fields(GeneratorSettings)}
    unknown = set(data) - names
    if unknown:
        raise InvalidInput(f"unknown generator settings {sorted(unknown)}")
    values = {name: tuple(value) if isinstance(value, list) else value for name, value in data.items()}
    for field in dataclasses.fields(GeneratorSettings):  # a file's types are checked here, not trusted
        if field.name in values and not _same_kind(values[field.name], field.default):
            raise InvalidInput(f"generator setting {field.name!r} must be {_kind_name(field.default)}, got {_short(values[field.name])}")
    for name in ("length_range", "variance_range", "dominance_range"):
        low, high = values.get(name, getattr(GeneratorSettings, name))
        if not 0.0 <= low <= high:
            raise InvalidInput(f"generator setting {name!r} must be (low, high) with 0 <= low <= high, got {_short(values.get(name))}")
    return GeneratorSettings(**values)  # a "coat" dict becomes a Coat there


def _same_kind(value, default) -> bool:
    """``value`` has the JSON type of ``default``: a bool, an int, a finite number, or a
    pair of finite numbers."""
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, int):
        return isinstance(value, int)
    if isinstance(default, float):
        return isinstance(value, (int, float)) and math.isfinite(value)
    if isinstance(default, tuple):
        return isinstance(value, tuple) and len(value) == len(default) and all(_same_kind(v, float(d)) for v, d in zip(value, default))
    return True


def _kind_name(default) -> str:
    if isinstance(default, bool):
        return "true or false"
    if isinstance(default, int):
        return "an integer"
    if isinstance(default, tuple):
        return f"a list of {len(default)} finite numbers"
    return "a finite number"


def _png_bytes(image: np.ndarray) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image), "RGB").save(buffer, format="PNG", compress_level=_PNG_LEVEL)
    return buffer.getvalue()


def typeset_bytes(typeset: TypeSet) -> bytes:
    """The ``.fts`` file of ``typeset`` as bytes (deterministic)."""
    _check_arrays(typeset, "type set")
    names = layer_names(typeset.shells.shape[0], colours=typeset.colours is not None)
    members = {"manifest.json": json.dumps(typeset.manifest, sort_keys=True, indent=1).encode() + b"\n"}
    for layers in ("shells", "normals", "colours"):
        for index, name in enumerate(names.get(layers, ())):
            members[name] = _png_bytes(getattr(typeset, layers)[index])
    for layer in ("fin", "fin_normals", "fin_colours"):
        if layer in names:
            members[names[layer]] = _png_bytes(getattr(typeset, layer))
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name in sorted(members):
            info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_STORED  # PNG and a small manifest: nothing to gain
            info.create_system = 3
            info.external_attr = 0o644 << 16
            archive.writestr(info, members[name])
    return buffer.getvalue()


def save_typeset(typeset: TypeSet, path: str | os.PathLike) -> None:
    """Write ``typeset`` to ``path`` (a ``.fts`` file) atomically; the same type set
    always gives the same bytes."""
    write_bytes_atomic(path, typeset_bytes(typeset))


def _check_arrays(typeset: TypeSet, where: str) -> None:
    shells = typeset.shells
    if shells.ndim != 4 or shells.shape[-1] != 3:
        raise InvalidInput(f"{where}: shells must have shape (S, H, W, 3), got {shells.shape}")
    S, H, W, _ = shells.shape
    expected = {"shells": (S, H, W, 3), "normals": (S, H, W, 3), "fin": (typeset.fin.shape[0], W, 3), "fin_normals": typeset.fin.shape}
    if (typeset.colours is None) != (typeset.fin_colours is None):
        raise InvalidInput(f"{where}: colours and fin_colours must be given together")
    if typeset.colours is not None:
        expected |= {"colours": (S, H, W, 3), "fin_colours": typeset.fin.shape}
    for name, shape in expected.items():
        array = getattr(typeset, name)
        if not isinstance(array, np.ndarray) or array.dtype != np.uint8 or array.shape != tuple(shape):
            got = f"{getattr(array, 'dtype', type(array).__name__)} {getattr(array, 'shape', '')}"
            raise InvalidInput(f"{where}: {name} must be uint8 of shape {tuple(shape)}, got {got}")


def load_typeset(path: str | os.PathLike) -> TypeSet:
    """Read and validate a ``.fts`` file.

    Raises :class:`~furfit.InvalidInput` if ``path`` cannot be read (or
    :class:`~furfit.ResourceLimit` if it is larger than any file furfit reads),
    :class:`~furfit.UnsupportedVersion` for another format version and
    :class:`~furfit.CorruptFile` for anything else wrong (not a zip, truncated, a
    missing or extra member, a bad manifest, a layer of the wrong size, mode or range,
    a member larger than its layer can be), each naming the file and the problem.
    """
    path = Path(path)
    raw = read_bytes(path, what="type set")
    try:
        return _parse(raw, path)
    except FurfitError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError, ValueError) as error:
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CorruptFile(f"{path}: not a readable .fts zip archive ({reason})") from None


def _parse(raw: bytes, path: Path) -> TypeSet:
    def corrupt(message: str) -> CorruptFile:
        return CorruptFile(f"{path}: {message}")

    archive = zipfile.ZipFile(io.BytesIO(raw))
    infos = {info.filename: info for info in archive.infolist()}
    if len(infos) != len(archive.infolist()):  # the dict kept only the last of a duplicated name
        seen = [info.filename for info in archive.infolist()]
        raise corrupt(f"member {next(name for name in seen if seen.count(name) > 1)!r} appears twice")
    if "manifest.json" not in infos:
        raise corrupt("no manifest.json (not a furfit type set, or truncated)")
    manifest = _parse_manifest(_read_member(archive, infos["manifest.json"], MAX_MANIFEST_BYTES, corrupt), path, corrupt)
    settings = _settings_from_json(manifest["settings"])
    # Before decoding a pixel: a small file of all-zero PNGs can claim gigabytes of maps.
    check_limit("typeset_texels", settings.shells * settings.size**2, what=f"{path} ({settings.shells} shells of {settings.size}x{settings.size})")
    coated = settings.coat is not None
    names = layer_names(settings.shells, colours=coated)
    if manifest["layers"] != names:
        raise corrupt("manifest layers do not match its settings")
    expected = {"manifest.json", *(name for value in names.values() for name in ([value] if isinstance(value, str) else value))}
    missing, extra = sorted(expected - set(infos)), sorted(set(infos) - expected)
    if missing:
        raise corrupt(f"missing member {missing[0]}" + (f" and {len(missing) - 1} more" if len(missing) > 1 else ""))
    if extra:
        raise corrupt(f"unexpected member {extra[0]}")

    def layer(name: str, height: int) -> np.ndarray:
        # A PNG of h x w x 3 bytes cannot legitimately be much larger than its raw pixels.
        limit = height * settings.size * 3 * 2 + 65536
        return _decode_png(_read_member(archive, infos[name], limit, corrupt), (height, settings.size), name, corrupt)

    size, fin_height = settings.size, settings.fin_height
    typeset = TypeSet(
        shells=np.stack([layer(name, size) for name in names["shells"]]),
        normals=np.stack([layer(name, size) for name in names["normals"]]),
        fin=layer(names["fin"], fin_height),
        fin_normals=layer(names["fin_normals"], fin_height),
        manifest=manifest,
        colours=np.stack([layer(name, size) for name in names["colours"]]) if coated else None,
        fin_colours=layer(names["fin_colours"], fin_height) if coated else None,
    )
    _check_ranges(typeset, corrupt)
    return typeset


def _read_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int, corrupt) -> bytes:
    if info.file_size > limit:
        raise corrupt(f"member {info.filename} is {info.file_size} bytes, more than its layer can be ({limit})")
    try:
        with archive.open(info) as handle:
            data = handle.read(limit + 1)  # never trust the declared size when inflating
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, NotImplementedError, RuntimeError) as error:  # bad CRC or deflate, truncated or bad offsets, unknown method, encrypted
        raise corrupt(f"member {info.filename} is damaged ({error})") from None
    if len(data) > limit:
        raise corrupt(f"member {info.filename} inflates beyond {limit} bytes")
    return data


def _parse_manifest(data: bytes, path: Path, corrupt) -> dict:
    try:
        manifest = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        raise corrupt(f"manifest.json is not valid JSON ({error})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise corrupt(f"manifest.json does not describe a {FORMAT!r} file")
    version = manifest.get("version")
    if version not in SUPPORTED_VERSIONS or isinstance(version, bool):
        raise UnsupportedVersion(f"{path}: format version {version!r} is not supported (this furfit reads versions {', '.join(map(str, SUPPORTED_VERSIONS))})")
    for key, kind in _MANIFEST_KEYS.items():
        if key not in manifest:
            raise corrupt(f"manifest.json lacks {key!r}")
        value = manifest[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            if abs(value) > 2**53:
                raise corrupt(f"manifest.json {key!r} = {value} is outside [0, 1]")
            value = manifest[key] = float(value)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise corrupt(f"manifest.json {key!r} has the wrong type ({type(value).__name__})")
    settings = manifest["settings"]
    try:
        parsed = _settings_from_json(settings)
        FurParams(**manifest["params"])
    except (InvalidInput, TypeError) as error:
        raise corrupt(f"manifest.json has invalid settings or params ({error})") from None
    if (parsed.coat is not None) != (version == VERSION):
        raise corrupt(f"format version {version} {'needs' if version == VERSION else 'cannot have'} settings['coat']")
    if parsed.shells > MAX_SHELLS or parsed.size > MAX_SIZE or parsed.fin_height > MAX_FIN_HEIGHT:
        raise corrupt(f"implausible sizes (shells {parsed.shells}, size {parsed.size}, fin_height {parsed.fin_height})")
    requested, placed, dropped = (manifest[key] for key in ("hairs_requested", "hairs_placed", "hairs_dropped"))
    if not (0 <= placed <= requested <= parsed.max_hairs and placed + dropped == requested):
        raise corrupt(f"inconsistent hair counts (requested {requested}, placed {placed}, dropped {dropped})")
    for key in ("density", "weight", "coverage"):
        if not 0.0 <= manifest[key] <= 1.0:
            raise corrupt(f"manifest.json {key!r} = {manifest[key]!r} is outside [0, 1]")
    return manifest


def _decode_png(data: bytes, shape: tuple[int, int], name: str, corrupt) -> np.ndarray:
    from PIL import Image

    try:
        image = Image.open(io.BytesIO(data))
        if image.format != "PNG":
            raise corrupt(f"member {name} is not a PNG")
        # Check the header before decoding a single pixel.
        if image.size != (shape[1], shape[0]) or image.mode != "RGB":
            raise corrupt(f"member {name} is {image.mode} {image.size[0]}x{image.size[1]}, expected RGB {shape[1]}x{shape[0]}")
        array = np.asarray(image.convert("RGB") if image.mode != "RGB" else image)
    except CorruptFile:
        raise
    except Exception as error:  # PIL raises many kinds for damaged data
        raise corrupt(f"member {name} is not a readable PNG ({type(error).__name__}: {error})") from None
    return np.ascontiguousarray(array, dtype=np.uint8)


def _check_ranges(typeset: TypeSet, corrupt) -> None:
    # Every stored direction points away from the skin (z > 0 encodes to >= 128).
    for name in ("normals", "fin_normals"):
        z = getattr(typeset, name)[..., 2]
        if z.size and z.min() < 128:
            raise corrupt(f"{name} has a direction pointing into the skin (z channel {int(z.min())} < 128)")
    settings = typeset.settings
    if not settings.thin_hairs:
        # Without thin hairs every texel is either hair (255) or empty (0) — but for a
        # coat's shell 0, whose skin cover is a fraction.
        for name in ("shells", "fin"):
            alpha = getattr(typeset, name)[..., 2]
            if name == "shells" and settings.coat is not None:
                alpha = alpha[1:]
            if np.any((alpha != 0) & (alpha != 255)):
                raise corrupt(f"{name} alpha has values other than 0 and 255")
