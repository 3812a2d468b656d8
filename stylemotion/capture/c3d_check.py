"""Structural check of a C3D file before ezc3d reads it.

ezc3d (C++) trusts the file: a damaged parameter section can crash the process and
a truncated data section loads silently with fewer frames. This walks the header and
the parameter records within their bounds (C3D file format, c3d.org) and checks the
data section fits in the file, so a bad file becomes a StylemotionError instead.
It also returns the POINT parameters the mapping needs (labels, units, rate).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

from stylemotion.errors import StylemotionError

BLOCK = 512
_TYPES = {-1: 1, 1: 1, 2: 2, 4: 4}   # C3D parameter type -> bytes per element


@dataclass
class C3DInfo:
    n_points: int
    first_frame: int
    last_frame: int
    float_data: bool
    rate_hz: float | None
    endian: str
    params: dict[str, dict[str, tuple[int, tuple[int, ...], bytes]]] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.last_frame - self.first_frame + 1

    def strings(self, group: str, name: str) -> list[str] | None:
        entry = self.params.get(group, {}).get(name)
        if entry is None or entry[0] != -1:
            return None
        _, dims, data = entry
        text = data.decode("latin-1")
        if len(dims) <= 1:
            return [text.strip()]
        width = dims[0]
        return [text[i:i + width].strip() for i in range(0, len(text), width)]

    def number(self, group: str, name: str) -> float | None:
        entry = self.params.get(group, {}).get(name)
        if entry is None or not entry[2]:
            return None
        kind, _, data = entry
        fmt = {1: "b", 2: "h", 4: "f"}.get(kind)
        if fmt is None:
            return None
        return float(struct.unpack(self.endian + fmt, data[:_TYPES[kind]])[0])


def check(path: Path) -> C3DInfo:
    def fail(message: str, where: str | None = None):
        raise StylemotionError(message, path=path, where=where)

    try:
        size = path.stat().st_size
        with open(path, "rb") as handle:
            header = handle.read(BLOCK)
            if len(header) < BLOCK or header[1] != 0x50:
                fail("this is not a C3D file (no C3D header: the second byte must be 0x50)")
            param_block = header[0]
            if param_block < 2 or (param_block - 1) * BLOCK + 4 > size:
                fail("the C3D header points to a parameter section outside the file: the "
                     "file is damaged or truncated")
            handle.seek((param_block - 1) * BLOCK)
            head = handle.read(4)
            processor = head[3]
            if processor not in (84, 85, 86):
                fail(f"unknown C3D processor type {processor} (84 Intel, 85 DEC, 86 MIPS): "
                     "the file is damaged")
            endian = ">" if processor == 86 else "<"
            n_blocks = head[2]
            section_end = min((param_block - 1) * BLOCK + max(n_blocks, 1) * BLOCK, size)
            handle.seek((param_block - 1) * BLOCK)
            section = handle.read(section_end - (param_block - 1) * BLOCK)
    except OSError as error:
        raise StylemotionError(f"cannot read the file: {error.strerror or error}", path=path) from None

    words = struct.unpack(endian + "BBHHHHH", header[:12])
    n_points, analog_words, first, last = words[2], words[3], words[4], words[5]
    sign_byte = {">": 12, "<": 15}[endian] if processor != 85 else 13
    float_data = bool(header[sign_byte] & 0x80)
    data_block = struct.unpack(endian + "H", header[16:18])[0]
    rate = None if processor == 85 else struct.unpack(endian + "f", header[20:24])[0]

    params = _walk(section, endian, fail)
    info = C3DInfo(n_points=n_points, first_frame=first, last_frame=last, float_data=float_data,
                   rate_hz=rate, endian=endian, params=params)

    used = info.number("POINT", "USED")
    if used is not None and int(used) != n_points and not (used < 0 and n_points):
        fail(f"the C3D header says {n_points} markers but POINT:USED says {int(used)}: "
             "the file is damaged")
    if last < first:
        fail(f"the C3D header's frame range {first}..{last} is empty")
    if n_points == 0:
        fail("the C3D file has no markers (POINT:USED = 0)")
    labels = info.strings("POINT", "LABELS") or []
    extra = 2
    while f"LABELS{extra}" in params.get("POINT", {}):
        labels += info.strings("POINT", f"LABELS{extra}") or []
        extra += 1
    if len(labels) < n_points:
        fail(f"the C3D file has {n_points} markers but only {len(labels)} labels in POINT:LABELS")
    if data_block < 2 or (data_block - 1) * BLOCK > size:
        fail("the C3D header's data start lies outside the file: the file is truncated")
    word = 4 if float_data else 2
    frame_bytes = (4 * n_points + analog_words) * word
    available = size - (data_block - 1) * BLOCK
    frames_in_file = available // frame_bytes if frame_bytes else 0
    if frames_in_file < info.n_frames:
        fail(f"the C3D data section is truncated: the header declares {info.n_frames} frames but "
             f"the file holds {frames_in_file}", where=f"frame {frames_in_file + 1}")
    return info


def _walk(section: bytes, endian: str, fail) -> dict:
    """Groups and parameters of the section; every length checked against its end."""
    groups: dict[int, str] = {}
    raw_params: list[tuple[int, str, int, tuple[int, ...], bytes]] = []
    pos = 4
    end = len(section)
    for _ in range(100_000):
        if pos + 2 > end:
            break
        nchar = struct.unpack("b", section[pos:pos + 1])[0]
        ident = struct.unpack("b", section[pos + 1:pos + 2])[0]
        if nchar == 0 or ident == 0:
            break
        length = abs(nchar)
        name_end = pos + 2 + length
        if name_end + 2 > end:
            fail("the C3D parameter section is cut off (a name runs past its end)")
        name = section[pos + 2:name_end].decode("latin-1").strip().upper()
        link = name_end
        next_offset = struct.unpack(endian + "h", section[link:link + 2])[0]
        body = link + 2
        if ident < 0:
            if body + 1 > end:
                fail("the C3D parameter section is cut off (group description)")
            groups[-ident] = name
        else:
            if body + 2 > end:
                fail(f"the C3D parameter {name} is cut off")
            kind = struct.unpack("b", section[body:body + 1])[0]
            if kind not in _TYPES:
                fail(f"the C3D parameter {name} has an unknown data type {kind}: the file is damaged")
            ndims = section[body + 1]
            if ndims > 7 or body + 2 + ndims > end:
                fail(f"the C3D parameter {name} has broken dimensions: the file is damaged")
            dims = tuple(section[body + 2:body + 2 + ndims])
            count = 1
            for d in dims:
                count *= d
            data_start = body + 2 + ndims
            data_end = data_start + count * _TYPES[kind]
            if data_end > end:
                fail(f"the C3D parameter {name} runs past the parameter section: the file is damaged")
            data = section[data_start:data_end]
            if kind == -1:
                width = dims[0] if dims else max(len(data), 1)
                for i in range(0, len(data), max(width, 1)):
                    try:
                        data[i:i + width].decode("utf-8")
                    except UnicodeDecodeError:
                        # ezc3d's Python layer crashes on such text; refuse it cleanly.
                        fail(f"the C3D parameter {name} holds text that is not UTF-8 "
                             "(a damaged file, or labels in a legacy code page): re-export "
                             "it with plain ASCII labels")
            raw_params.append((ident, name, kind, dims, data))
        if next_offset == 0:
            break
        new_pos = link + next_offset
        if new_pos <= pos or new_pos > end:
            fail("the C3D parameter section has a broken link between records: the file is damaged")
        pos = new_pos
    params: dict[str, dict] = {}
    for ident, name, kind, dims, data in raw_params:
        group = groups.get(ident)
        if group is None:
            continue
        params.setdefault(group, {})[name] = (kind, dims, data)
    if "POINT" not in params:
        fail("the C3D file has no POINT parameter group: the file is damaged")
    return params
