"""NumPy arrays to Arrow tables and back, without the pandas import that pyarrow's own calls make.

``pa.table`` and ``to_numpy`` import pandas on the way (a quarter to a third of a second,
once per process), although fieldtest's tables hold nothing but numbers and booleans.
These go through Arrow buffers and DLPack instead, with the same results.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def arrow_table(columns: Mapping[str, np.ndarray]):
    """Equal-length NumPy arrays as a pyarrow Table, without copying numbers.

    ``pa.table`` does the same, but it imports pandas on the way (a third of a second, once
    per process). Numbers become Arrow arrays over the same memory; booleans are packed
    into bits, as Arrow stores them; anything else is left to ``pa.array``.
    """
    import pyarrow as pa

    arrays = []
    for values in columns.values():
        a = np.ascontiguousarray(values)
        if a.dtype == bool:
            bits = pa.py_buffer(np.packbits(a, bitorder="little"))
            arrays.append(pa.Array.from_buffers(pa.bool_(), a.size, [None, bits]))
        elif a.dtype.kind in "fiu" and a.ndim == 1 and a.dtype.isnative:
            arrays.append(pa.Array.from_buffers(pa.from_numpy_dtype(a.dtype), a.size, [None, pa.py_buffer(a)]))
        else:
            arrays.append(pa.array(a))
    return pa.Table.from_arrays(arrays, names=list(columns))


def column_array(column) -> np.ndarray:
    """A pyarrow column as NumPy gives it: a view of one chunk of numbers without nulls, else a copy.

    ``ChunkedArray.to_numpy`` does the same, but its converter imports pandas (a third of a
    second, once per process) even for plain floats; DLPack does not. Booleans, which Arrow
    packs into bits, are unpacked by NumPy (a cast by ``pyarrow.compute`` would import it, a
    tenth of a second). Time stamps are their 64-bit counts, viewed as ``datetime64`` of their
    unit (the time zone, as ``to_numpy`` does too, is dropped: the counts are UTC). Anything
    else (nulls, strings) is left to ``to_numpy``.
    """
    import pyarrow as pa

    chunks = column.chunks
    kind = column.type
    if not chunks or column.null_count or not (pa.types.is_floating(kind) or pa.types.is_integer(kind)
                                               or pa.types.is_boolean(kind) or pa.types.is_timestamp(kind)):
        return column.to_numpy()
    if pa.types.is_boolean(kind):
        return np.concatenate([_bools(c) for c in chunks])
    if pa.types.is_timestamp(kind):
        counts = column_array(pa.chunked_array([c.view(pa.int64()) for c in chunks], pa.int64()))
        return counts.view(f"datetime64[{kind.unit}]")
    if len(chunks) == 1:
        return np.from_dlpack(chunks[0])
    return np.concatenate([np.from_dlpack(c) for c in chunks])


def _bools(chunk) -> np.ndarray:
    """A boolean Arrow array without nulls as NumPy booleans: its bits, from the array's offset on."""
    bits = np.frombuffer(chunk.buffers()[1], dtype=np.uint8)
    return np.unpackbits(bits, count=chunk.offset + len(chunk), bitorder="little")[chunk.offset:].view(bool)
