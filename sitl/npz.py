"""Writing ``.npz`` files (a zip of ``.npy`` members) with the members deflated on threads, and
the members deflating would hardly shrink stored.

Owns: :func:`write_npz`, whose bytes are those of ``zipfile.ZipFile(path, "w")`` with each
member written through ``ZipFile.open(info, "w", force_zip64=True)`` by
``numpy.lib.format.write_array`` (numpy's ``savez_compressed`` layout), ``info`` a
``ZipInfo(f"{key}.npy")`` deflated at the level given or, where :func:`worth_deflating` says no,
stored. Must not touch: what the arrays mean (:mod:`sitl.trace`).

Why not zipfile itself: it deflates one member after the other in the calling thread, and
deflating is nearly all of the cost of a trace. zlib lets go of the GIL while it deflates, so
the members are deflated side by side on threads, each through the very calls zipfile's writer
makes (CRC-32 and ``compressobj.compress`` per write numpy makes, then ``flush``), and the zip
records around them are packed as zipfile packs them (the headers by zipfile's own
:meth:`zipfile.ZipInfo.FileHeader`).

Why some members are stored: a float64 signal with noise in its last bits (a trace's true and
measured state, its commands) deflates by only ~17 % at level 1, at ~21 ms per MB, while the
smooth or constant members shrink to 0–30 %. For a 300 s run at 100 Hz, storing the three noisy
members takes the trace from ~0.17 s of deflating to ~0.03 s, for a file ~18 % larger
(7.7 MB instead of 6.6). ``numpy.load`` reads either method.
"""

from __future__ import annotations

import os
import struct
import zipfile
import zlib
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

# zip record layouts (PKWARE APPNOTE 4.3.12, 4.3.14–16), as zipfile packs them
_CENTRAL_DIR = struct.Struct("<4s4B4HL2L5H2L")
_CENTRAL_DIR_SIG = b"PK\001\002"
_END = struct.Struct("<4s4H2LH")
_END_SIG = b"PK\005\006"
_END64 = struct.Struct("<4sQ2H2L4Q")
_END64_SIG = b"PK\x06\x06"
_END64_LOCATOR = struct.Struct("<4sLQL")
_END64_LOCATOR_SIG = b"PK\x06\x07"
#: header id of the zip64 extra field
_ZIP64_EXTRA_ID = 1
#: size of the zip64 end record after its signature and size fields [bytes]
_END64_BODY_BYTES = 44
#: members' permissions (``?rw-------``), as zipfile gives a member written through open()
_MEMBER_MODE = 0o600
#: raw deflate, no zlib header (zip's method 8)
_RAW_DEFLATE_WBITS = -15
#: a member whose samples deflate to more than this share of their size is stored: deflating
#: it would save less than 30 % of its bytes
STORE_ABOVE_RATIO = 0.7
#: the samples of a member :func:`worth_deflating` deflates: this many, evenly spaced inside it
#: (not at its ends: a run's first and last seconds on the ground are constant) ...
_SAMPLES = 4
#: ... of this many bytes each
_SAMPLE_BYTES = 8192
#: a member smaller than this is deflated without sampling (all of it costs ~3 ms) [bytes]
_SAMPLED_ABOVE_BYTES = 128 * 1024


def worth_deflating(array: np.ndarray, level: int) -> bool:
    """Whether ``array``'s member is deflated (at zlib ``level``) rather than stored: a small
    one always; a larger one unless :data:`_SAMPLES` samples of its bytes deflate to more than
    :data:`STORE_ABOVE_RATIO` of their size."""
    data = np.ascontiguousarray(array).reshape(-1).view(np.uint8)
    if data.nbytes < _SAMPLED_ABOVE_BYTES:
        return True
    deflated = 0
    for i in range(1, _SAMPLES + 1):
        start = (data.nbytes - _SAMPLE_BYTES) * i // (_SAMPLES + 1)
        deflated += len(zlib.compress(data[start:start + _SAMPLE_BYTES].tobytes(), level))
    return deflated <= STORE_ABOVE_RATIO * _SAMPLES * _SAMPLE_BYTES


class _Member:
    """The file object ``write_array`` writes one member into: the CRC, size and bytes (deflated
    at ``level``, or as they are with ``level`` None) that zipfile's member writer computes from
    the same writes."""

    def __init__(self, level: int | None) -> None:
        self._deflate = None if level is None else zlib.compressobj(level, zlib.DEFLATED, _RAW_DEFLATE_WBITS)
        self.deflated = level is not None
        self._parts: list[bytes] = []
        self.crc = 0
        self.size = 0

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        self.size += view.nbytes
        self.crc = zlib.crc32(view, self.crc)
        if self._deflate is not None:
            self._parts.append(self._deflate.compress(view))
        else:  # numpy writes fresh bytes objects: kept, not copied
            self._parts.append(data if isinstance(data, bytes) else bytes(view))
        return view.nbytes

    def finish(self) -> bytes:
        if self._deflate is not None:
            self._parts.append(self._deflate.flush())
        return b"".join(self._parts)


def _npy_member(array: np.ndarray, level: int) -> tuple[_Member, bytes]:
    a = np.asanyarray(array)
    member = _Member(level if worth_deflating(a, level) else None)
    np.lib.format.write_array(member, a, allow_pickle=False)  # type: ignore[arg-type]
    return member, member.finish()


def _central_dir_record(info: zipfile.ZipInfo) -> bytes:
    dt = info.date_time
    dosdate = (dt[0] - 1980) << 9 | dt[1] << 5 | dt[2]
    dostime = dt[3] << 11 | dt[4] << 5 | (dt[5] // 2)
    extra: list[int] = []
    file_size, compress_size, header_offset = info.file_size, info.compress_size, info.header_offset
    if file_size > zipfile.ZIP64_LIMIT or compress_size > zipfile.ZIP64_LIMIT:
        extra += [file_size, compress_size]
        file_size = compress_size = 0xFFFFFFFF
    if header_offset > zipfile.ZIP64_LIMIT:
        extra.append(header_offset)
        header_offset = 0xFFFFFFFF
    extra_data = b""
    min_version = 0
    if extra:
        extra_data = struct.pack("<HH" + "Q" * len(extra), _ZIP64_EXTRA_ID, 8 * len(extra), *extra)
        min_version = zipfile.ZIP64_VERSION  # type: ignore[attr-defined]
    name = info.filename.encode("ascii")
    return _CENTRAL_DIR.pack(
        _CENTRAL_DIR_SIG, max(min_version, info.create_version), info.create_system,
        max(min_version, info.extract_version), info.reserved, info.flag_bits, info.compress_type,
        dostime, dosdate, info.CRC, compress_size, file_size, len(name), len(extra_data), 0, 0,
        info.internal_attr, info.external_attr, header_offset) + name + extra_data


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], level: int) -> None:
    """Write ``arrays`` (ASCII keys) as ``path``, each as member ``{key}.npy`` deflated at zlib
    ``level`` (or stored, :func:`worth_deflating`), in the order given."""
    workers = max(1, min(len(arrays), os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        members = list(pool.map(lambda a: _npy_member(a, level), arrays.values()))
    infos = []
    with Path(path).open("wb") as fh:
        for key, (member, data) in zip(arrays, members, strict=True):
            info = zipfile.ZipInfo(f"{key}.npy")
            info.compress_type = zipfile.ZIP_DEFLATED if member.deflated else zipfile.ZIP_STORED
            info.external_attr = _MEMBER_MODE << 16
            info.CRC, info.file_size, info.compress_size = member.crc, member.size, len(data)
            info.header_offset = fh.tell()
            fh.write(info.FileHeader(zip64=True))
            fh.write(data)
            infos.append(info)
        start_dir = fh.tell()
        for info in infos:
            fh.write(_central_dir_record(info))
        end_dir = fh.tell()
        count, size, offset = len(infos), end_dir - start_dir, start_dir
        if count > zipfile.ZIP_FILECOUNT_LIMIT or offset > zipfile.ZIP64_LIMIT or size > zipfile.ZIP64_LIMIT:
            v = zipfile.ZIP64_VERSION  # type: ignore[attr-defined]
            fh.write(_END64.pack(_END64_SIG, _END64_BODY_BYTES, v, v, 0, 0, count, count, size, offset))
            fh.write(_END64_LOCATOR.pack(_END64_LOCATOR_SIG, 0, end_dir, 1))
            count, size, offset = min(count, 0xFFFF), min(size, 0xFFFFFFFF), min(offset, 0xFFFFFFFF)
        fh.write(_END.pack(_END_SIG, 0, 0, count, count, size, offset, 0))
