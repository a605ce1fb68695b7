"""Photo-sphere metadata: the GPano XMP that 360° viewers and photo services read.

A spherical (equirectangular) panorama is a window of the full sphere's 2π × π image; GPano says
how large that full image is and where the window sits in it, so that a viewer places a partial
sphere (a strip that does not reach the poles, a turn of less than 360°) correctly:
``FullPanoWidthPixels`` = 2π × scale, ``FullPanoHeightPixels`` = its half,
``CroppedAreaImageWidth/HeightPixels`` the image's size, ``CroppedAreaLeftPixels`` where its left
edge is (longitude −180° at 0), ``CroppedAreaTopPixels`` where its top edge is (the zenith at 0).

The packet is embedded into a written JPEG (an APP1 segment after the JFIF one) or PNG (an
``iTXt`` chunk ``XML:com.adobe.xmp`` after the header), by rewriting the file's bytes before it is
renamed into place.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

__all__ = ["PhotoSphere", "photo_sphere", "canvas_sphere", "gpano_xmp", "embed_xmp", "XMP_SUFFIXES"]

#: The formats the packet is embedded in.
XMP_SUFFIXES = (".jpg", ".jpeg", ".png")
_JPEG_XMP = b"http://ns.adobe.com/xap/1.0/\x00"


@dataclass(frozen=True)
class PhotoSphere:
    """Where an equirectangular image sits in its full sphere (pixels)."""

    full_width: int
    full_height: int
    width: int
    height: int
    left: int
    top: int

    @property
    def full_turn(self) -> bool:
        return self.width >= self.full_width


def photo_sphere(projection: str, offset, scale: float, size: tuple[int, int]) -> PhotoSphere | None:
    """The sphere of a panorama in the ``spherical`` projection whose pixel (0, 0) is the
    projection's point ``offset`` (longitude, latitude in radians, y down) at ``scale`` pixels per
    radian, ``size`` (width, height); None for another projection."""
    if projection != "spherical" or not scale > 0:
        return None
    full_w = int(round(2 * math.pi * scale))
    full_h = full_w // 2
    w, h = int(size[0]), int(size[1])
    left = int(round((float(offset[0]) + math.pi) * scale)) % max(full_w, 1)
    top = int(round((float(offset[1]) + math.pi / 2) * scale))
    return PhotoSphere(full_w, full_h, min(w, full_w), h, left, max(0, min(top, full_h - 1)))


def canvas_sphere(projection: str, canvas, origin, size: tuple[int, int]) -> PhotoSphere | None:
    """The sphere of the region of ``canvas`` (a :class:`~stitcher.compositing.warping.Canvas`)
    whose corner is canvas pixel ``origin`` (x, y; a crop's corner) and whose size is ``size``;
    None for a projection other than ``spherical``."""
    offset = (canvas.offset[0] + origin[0] / canvas.scale, canvas.offset[1] + origin[1] / canvas.scale)
    return photo_sphere(projection, offset, canvas.scale, size)


def gpano_xmp(s: PhotoSphere) -> bytes:
    """The XMP packet (UTF-8) of ``s``."""
    fields = {
        "ProjectionType": "equirectangular", "UsePanoramaViewer": "True",
        "FullPanoWidthPixels": s.full_width, "FullPanoHeightPixels": s.full_height,
        "CroppedAreaImageWidthPixels": s.width, "CroppedAreaImageHeightPixels": s.height,
        "CroppedAreaLeftPixels": s.left, "CroppedAreaTopPixels": s.top,
    }
    attrs = "\n".join(f'    GPano:{k}="{v}"' for k, v in fields.items())
    return ('<?xpacket begin="\ufeff" id="W5M0MpCehiHzreSzNTczkc9d"?>\n'
            '<x:xmpmeta xmlns:x="adobe:ns:meta/">\n'
            ' <rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">\n'
            '  <rdf:Description rdf:about="" xmlns:GPano="http://ns.google.com/photos/1.0/panorama/"\n'
            f'{attrs}/>\n'
            ' </rdf:RDF>\n'
            '</x:xmpmeta>\n'
            '<?xpacket end="w"?>').encode("utf-8")


def _jpeg(data: bytes, xmp: bytes) -> bytes:
    if data[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG stream")
    payload = _JPEG_XMP + xmp
    if len(payload) + 2 > 0xFFFF:
        raise ValueError("XMP packet too large for one JPEG segment")
    at = 2
    if data[2:4] == b"\xff\xe0":  # after the JFIF header, where readers expect it
        at = 4 + struct.unpack(">H", data[4:6])[0]
    return data[:at] + b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload + data[at:]


def _png(data: bytes, xmp: bytes) -> bytes:
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG stream")
    ihdr_end = 8 + 12 + struct.unpack(">I", data[8:12])[0]
    body = b"XML:com.adobe.xmp\x00\x00\x00\x00\x00" + xmp  # keyword, uncompressed, no language, no translation
    chunk = struct.pack(">I", len(body)) + b"iTXt" + body + struct.pack(">I", zlib.crc32(b"iTXt" + body) & 0xFFFFFFFF)
    return data[:ihdr_end] + chunk + data[ihdr_end:]


def embed_xmp(path: str | Path, suffix: str, xmp: bytes) -> None:
    """Insert the XMP packet into the JPEG or PNG file at ``path`` (its format by ``suffix``)."""
    p = Path(path)
    data = p.read_bytes()
    p.write_bytes(_jpeg(data, xmp) if suffix.lower() in (".jpg", ".jpeg") else _png(data, xmp))
