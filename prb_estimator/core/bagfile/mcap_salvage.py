"""
Read what a truncated MCAP file still holds (a recording that was killed, or a cut copy).

An MCAP file is a magic, then records ``opcode u8, length u64, body``; messages sit in Chunk
records (possibly compressed) or at top level. This scanner walks the records from the start
and stops at the first one that is incomplete, returning every schema, channel and message
that was complete before it. Summary, index and footer records are not needed (and are what a
truncated file lacks). Spec: https://mcap.dev/spec.
"""
from __future__ import annotations

import struct
import sys
from dataclasses import dataclass, field

MAGIC = b'\x89MCAP0\r\n'
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x03, 0x04, 0x05, 0x06
OP_FOOTER, OP_DATA_END = 0x02, 0x0F


@dataclass
class Salvage:
    schemas: dict = field(default_factory=dict)     # id → (name, encoding, data str)
    # id → (topic, schema_id, encoding, metadata dict)
    channels: dict = field(default_factory=dict)
    messages: list = field(default_factory=list)    # (log_time ns, channel id, bytes)
    complete: bool = False                          # the data section ended normally
    stopped_at: int = 0                             # byte offset where the scan stopped
    size: int = 0
    problem: str = ''


def _string(buf, off):
    (n,) = struct.unpack_from('<I', buf, off)
    off += 4
    if off + n > len(buf):
        raise ValueError('string runs past its record')
    return bytes(buf[off:off + n]).decode('utf-8'), off + n


def _decompress(kind: str, data: bytes, size: int) -> bytes:
    if not kind:
        return data
    if kind == 'zstd':
        if sys.version_info >= (3, 14):
            from compression import zstd
        else:
            from backports import zstd
        return zstd.decompress(data)
    if kind == 'lz4':
        from lz4.frame import decompress
        return decompress(data)
    raise ValueError(f'unknown chunk compression {kind!r}')


def _records(buf, start: int, end: int, out: Salvage, top: bool) -> int:
    """Parse records in buf[start:end]; returns the offset after the last complete one."""
    off = start
    while off + 9 <= end:
        op = buf[off]
        (n,) = struct.unpack_from('<Q', buf, off + 1)
        body = off + 9
        if body + n > end:
            break                                   # incomplete record: the file was cut here
        rec = memoryview(buf)[body:body + n]
        if op == OP_SCHEMA:
            (sid,) = struct.unpack_from('<H', rec, 0)
            name, o = _string(rec, 2)
            enc, o = _string(rec, o)
            (dn,) = struct.unpack_from('<I', rec, o)
            out.schemas[sid] = (name, enc, bytes(rec[o + 4:o + 4 + dn]).decode('utf-8', 'replace'))
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from('<HH', rec, 0)
            topic, o = _string(rec, 4)
            enc, o = _string(rec, o)
            (mn,) = struct.unpack_from('<I', rec, o)
            meta, o, stop = {}, o + 4, o + 4 + mn
            while o < stop:
                k, o = _string(rec, o)
                v, o = _string(rec, o)
                meta[k] = v
            out.channels[cid] = (topic, sid, enc, meta)
        elif op == OP_MESSAGE:
            cid, _seq, log_time, _pub = struct.unpack_from('<HIQQ', rec, 0)
            out.messages.append((log_time, cid, bytes(rec[22:])))
        elif op == OP_CHUNK and top:
            _t0, _t1, usize, _crc = struct.unpack_from('<QQQI', rec, 0)
            kind, o = _string(rec, 28)
            (rn,) = struct.unpack_from('<Q', rec, o)
            data = _decompress(kind, bytes(rec[o + 8:o + 8 + rn]), usize)
            _records(data, 0, len(data), out, top=False)
        elif op in (OP_DATA_END, OP_FOOTER) and top:
            out.complete = True
            return body + n
        off = body + n
    return off


def salvage(path) -> Salvage:
    """Return every complete schema, channel and message of an MCAP file, however it ends."""
    with open(path, 'rb') as f:
        buf = f.read()
    out = Salvage(size=len(buf))
    if buf[:8] != MAGIC:
        out.problem = 'not an MCAP file (bad magic)'
        return out
    try:
        out.stopped_at = _records(buf, 8, len(buf), out, top=True)
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        out.problem = f'damaged record: {exc}'
    if not out.complete and not out.problem:
        out.problem = (f'file ends early: {len(buf) - out.stopped_at} trailing byte(s) of an '
                       'incomplete record')
    out.messages.sort(key=lambda m: m[0])
    return out
