"""Craft malformed inputs for the robustness tests, and write the small seeded corpus in
``tests/fuzz_corpus/`` (run ``python tests/make_fuzz_corpus.py``; deterministic).

The crafting functions are imported by ``tests/test_robust_*.py``. Images are built byte
by byte (a minimal PNG encoder) so that the corpus can hold things Pillow will not
write: 16-bit RGB, a 40000×40000 header with no pixel data, broken checksums.

Corpus files are named ``<kind>-<case>.<ext>``; :data:`EXPECTED` maps each to the error
class name ``load_image``/the readers must raise (or ``"ok"``).
"""

from __future__ import annotations

import io
import struct
import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np

CORPUS = Path(__file__).resolve().parent / "fuzz_corpus"


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_bytes(pixels: np.ndarray, *, depth: int = 8, palette: np.ndarray | None = None, transparency: bytes | None = None) -> bytes:
    """A PNG of ``pixels`` (H, W) grey / (H, W, 2) grey+alpha / (H, W, 3) RGB / (H, W, 4)
    RGBA at bit ``depth`` 8 or 16; with ``palette`` (N, 3) uint8, ``pixels`` (H, W) are
    indices (colour type 3) and ``transparency`` the tRNS alpha bytes."""
    pixels = np.asarray(pixels)
    height, width = pixels.shape[:2]
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    colour_type = 3 if palette is not None else {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    raw = pixels.astype(">u2" if depth == 16 else "u1").reshape(height, -1)
    rows = b"".join(b"\0" + row.tobytes() for row in raw)  # filter type 0 on every row
    chunks = [png_chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, depth, colour_type, 0, 0, 0))]
    if palette is not None:
        chunks.append(png_chunk(b"PLTE", np.asarray(palette, np.uint8).tobytes()))
        if transparency is not None:
            chunks.append(png_chunk(b"tRNS", transparency))
    chunks += [png_chunk(b"IDAT", zlib.compress(rows)), png_chunk(b"IEND", b"")]
    return b"\x89PNG\r\n\x1a\n" + b"".join(chunks)


def png_header_only(width: int, height: int) -> bytes:
    """A valid PNG signature and IHDR claiming ``width`` × ``height`` RGB, a token IDAT
    and no real pixel data: a decompression bomb's header at no cost."""
    ihdr = png_chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
    return b"\x89PNG\r\n\x1a\n" + ihdr + png_chunk(b"IDAT", zlib.compress(b"\0" * 64)) + png_chunk(b"IEND", b"")


def gif_header_only(width: int, height: int) -> bytes:
    """A GIF whose screen and one frame claim ``width`` × ``height``, with a few bytes of data."""
    screen = struct.pack("<HHBBB", width, height, 0x80, 0, 0) + b"\0\0\0\xff\xff\xff"  # 2-colour table
    frame = b"," + struct.pack("<HHHHB", 0, 0, width, height, 0) + b"\x02\x02\x44\x01\x00"
    return b"GIF89a" + screen + frame + b";"


def encoded(pixels: np.ndarray, format: str, **options) -> bytes:
    """``pixels`` (uint8) encoded by Pillow in ``format`` (JPEG, GIF, BMP, TIFF, WEBP …)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.asarray(pixels, np.uint8)).save(buffer, format=format, **options)
    return buffer.getvalue()


def jpeg_with_orientation(pixels: np.ndarray, orientation: int) -> bytes:
    from PIL import Image

    image = Image.fromarray(np.asarray(pixels, np.uint8))
    exif = Image.Exif()
    exif[0x0112] = orientation
    buffer = io.BytesIO()
    image.save(buffer, format="JPEG", quality=95, exif=exif.tobytes())
    return buffer.getvalue()


def zip_bytes(members: dict[str, bytes], *, compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as archive:
        for name, data in members.items():
            archive.writestr(zipfile.ZipInfo(name, date_time=(2004, 1, 1, 0, 0, 0)), data, compress_type=compression)
    return buffer.getvalue()


def zip_claiming_size(name: str, claimed: int) -> bytes:
    """A zip whose one member's headers claim ``claimed`` uncompressed bytes (a zip bomb's
    headers), holding a few stored bytes."""
    data = zip_bytes({name: b"tiny"}, compression=zipfile.ZIP_STORED)
    real = struct.pack("<I", 4)
    fake = struct.pack("<I", min(claimed, 0xFFFFFFFE))
    # local header: uncompressed size at offset 22; central directory entry: at 24
    local = data.index(b"PK\x03\x04")
    central = data.index(b"PK\x01\x02")
    data = bytearray(data)
    assert data[local + 22 : local + 26] == real and data[central + 24 : central + 28] == real
    data[local + 22 : local + 26] = fake
    data[central + 24 : central + 28] = fake
    return bytes(data)


def zip_members(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        return {info.filename: archive.read(info) for info in archive.infolist()}


def _patch_headers(data: bytes, local_offset: int, central_offset: int, value: bytes, *, first_only: bool = True) -> bytes:
    """Overwrite a field of the local and the central header of the first member (or all)."""
    data = bytearray(data)
    for signature, offset in ((b"PK\x03\x04", local_offset), (b"PK\x01\x02", central_offset)):
        start = 0
        while (at := data.find(signature, start)) >= 0:
            data[at + offset : at + offset + len(value)] = value
            start = at + 4
            if first_only:
                break
    return bytes(data)


def zip_bad_deflate(members: dict[str, bytes], victim: str) -> bytes:
    """Deflated members with ``victim``'s compressed stream replaced by invalid deflate
    data (block type 3) of the same length: sizes and CRC still claim the original."""
    data = bytearray(zip_bytes(members))
    with zipfile.ZipFile(io.BytesIO(bytes(data))) as archive:
        info = archive.getinfo(victim)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start : start + info.compress_size] = b"\xff" * info.compress_size
    return bytes(data)


def zip_unknown_compression(data: bytes) -> bytes:
    """The first member says it uses compression method 99."""
    return _patch_headers(data, 8, 10, struct.pack("<H", 99))


def zip_future_version(data: bytes) -> bytes:
    """The first member needs "zip version 25.5" to extract."""
    return _patch_headers(data, 4, 6, struct.pack("<H", 255))


def zip_bad_directory_offset(data: bytes) -> bytes:
    """The end record puts the central directory past the end of the file, so zipfile
    computes members' offsets as negative."""
    data = bytearray(data)
    end = data.rindex(b"PK\x05\x06")
    (offset,) = struct.unpack("<I", data[end + 16 : end + 20])
    data[end + 16 : end + 20] = struct.pack("<I", offset + 0x400)
    return bytes(data)


def _gradient(height: int, width: int, channels: int) -> np.ndarray:
    y, x = np.mgrid[0:height, 0:width]
    planes = [(x * 255 // max(width - 1, 1)), (y * 255 // max(height - 1, 1)), ((x + y) * 127 // max(width + height - 2, 1)), np.full_like(x, 200)]
    return np.stack(planes[:channels], axis=-1).astype(np.uint8)


def corpus_files() -> dict[str, bytes]:
    """name -> content of every corpus file (all under ~1 KB)."""
    rgb = _gradient(6, 8, 3)
    good_png = png_bytes(rgb)
    files = {
        "image-grey.png": png_bytes(rgb[..., 0]),
        "image-rgba.png": png_bytes(_gradient(6, 8, 4)),
        "image-rgb16.png": png_bytes(rgb.astype(np.uint16) * 257, depth=16),
        "image-grey16.png": png_bytes(rgb[..., 0].astype(np.uint16) * 257, depth=16),
        "image-palette.png": png_bytes(np.arange(48).reshape(6, 8) % 4, palette=np.array([[0, 0, 0], [255, 0, 0], [0, 255, 0], [0, 0, 255]]), transparency=b"\xff\x80"),
        "image-1x1.png": png_bytes(np.array([[[10, 20, 30]]], np.uint8)),
        "image-huge-header.png": png_header_only(40000, 40000),
        "image-truncated.png": good_png[: len(good_png) // 2],
        "image-bad-crc.png": good_png[:40] + bytes([good_png[40] ^ 0xFF]) + good_png[41:],
        "image-empty.png": b"",
        "image-not-an-image.png": b"this is a text file, not an image\n",
        "image-zero-width.png": png_header_only(0, 10),
        "image-truncated.jpg": encoded(rgb, "JPEG")[:150],
        "image-huge-header.gif": gif_header_only(65535, 65535),
    }
    valid = CORPUS / "typeset-valid.fts"
    if valid.exists():  # written by main() with the generator; the rest derive from it
        files.update(typeset_corpus(valid.read_bytes()))
    return files


def typeset_corpus(valid: bytes) -> dict[str, bytes]:
    """Malformed ``.fts`` files derived from a valid one."""
    import json

    members = zip_members(valid)
    manifest = json.loads(members["manifest.json"])

    def with_manifest(**changes) -> bytes:
        return zip_bytes({**members, "manifest.json": json.dumps({**manifest, **changes}).encode()}, compression=zipfile.ZIP_STORED)

    without_shell = {name: data for name, data in members.items() if name != "shells/01.png"}
    return {
        "typeset-truncated.fts": valid[: len(valid) * 3 // 4],
        "typeset-not-a-zip.fts": b"PK\x03\x04 but not really a zip archive",
        "typeset-version-99.fts": with_manifest(version=99),
        "typeset-missing-member.fts": zip_bytes(without_shell, compression=zipfile.ZIP_STORED),
        "typeset-wrong-member.fts": zip_bytes({**members, "shells/01.png": members["fin.png"]}, compression=zipfile.ZIP_STORED),
        "typeset-nan-density.fts": with_manifest(density=float("nan")),
        "typeset-overflow-density.fts": with_manifest(density=2**2000),
        "typeset-ragged-params.fts": with_manifest(params={**manifest["params"], "curliness": [None, []]}),
        "typeset-huge-sizes.fts": with_manifest(settings={**manifest["settings"], "shells": 100000, "size": 1 << 20}),
        "typeset-member-bomb.fts": zip_claiming_size("manifest.json", 4_000_000_000),
        "typeset-bad-deflate.fts": zip_bad_deflate(members, "shells/00.png"),
        "typeset-unknown-compression.fts": zip_unknown_compression(valid),
        "typeset-future-zip-version.fts": zip_future_version(valid),
        "typeset-bad-directory-offset.fts": zip_bad_directory_offset(valid),
    }


def _write_valid_typeset() -> None:
    """A tiny valid type set (2 shells of 32×32), made by the generator."""
    from furfit.model import FurParams, GeneratorSettings
    from furfit.model._generator import generate_typeset
    from furfit.model._typeset import typeset_bytes

    settings = GeneratorSettings(shells=2, size=32, fin_height=2, max_hairs=20)
    typeset = generate_typeset(0, FurParams(0.5, 0.5, 0.5), settings=settings)
    (CORPUS / "typeset-valid.fts").write_bytes(typeset_bytes(typeset))


#: corpus file -> what ``load_image`` does with it: "ok" or the error class name.
EXPECTED = {
    "image-grey.png": "ok",
    "image-rgba.png": "ok",
    "image-rgb16.png": "ok",
    "image-grey16.png": "ok",
    "image-palette.png": "ok",
    "image-1x1.png": "ok",
    "image-huge-header.png": "ResourceLimit",
    "image-truncated.png": "CorruptFile",
    "image-bad-crc.png": "CorruptFile",
    "image-empty.png": "CorruptFile",
    "image-not-an-image.png": "CorruptFile",
    "image-zero-width.png": "CorruptFile",
    "image-truncated.jpg": "CorruptFile",
    "image-huge-header.gif": "ResourceLimit",
    "typeset-valid.fts": "ok",
    "typeset-truncated.fts": "CorruptFile",
    "typeset-not-a-zip.fts": "CorruptFile",
    "typeset-version-99.fts": "UnsupportedVersion",
    "typeset-missing-member.fts": "CorruptFile",
    "typeset-wrong-member.fts": "CorruptFile",
    "typeset-nan-density.fts": "CorruptFile",
    "typeset-overflow-density.fts": "CorruptFile",
    "typeset-ragged-params.fts": "CorruptFile",
    "typeset-huge-sizes.fts": "CorruptFile",
    "typeset-member-bomb.fts": "CorruptFile",
    "typeset-bad-deflate.fts": "CorruptFile",
    "typeset-unknown-compression.fts": "CorruptFile",
    "typeset-future-zip-version.fts": "CorruptFile",
    "typeset-bad-directory-offset.fts": "CorruptFile",
}


def main() -> None:
    sys.path.insert(0, str(CORPUS.parent.parent))  # run as a script from anywhere
    CORPUS.mkdir(exist_ok=True)
    _write_valid_typeset()
    for name, content in corpus_files().items():
        (CORPUS / name).write_bytes(content)
    print(f"wrote {len(corpus_files())} files to {CORPUS}")


if __name__ == "__main__":
    main()
