"""The candidate spool: each batch's candidate voxels go to disk as they come, so that a run
holds in memory what one batch makes, not what the whole volume makes.

One anonymous temporary file per column of the result cache (coords, cube, core, probs,
rays, colors), appended to batch after batch in the order the cache's rows will have. The
files are `tempfile.TemporaryFile`s: on POSIX unlinked as soon as they exist, so nothing
appears in the folder and the disk space comes back when the spool is closed, when the
process ends, and even when it is killed (on Windows they are visible while open and
deleted on close). Nothing of the user's is ever touched. Once the network is done,
`read` allocates each column once, now that the row count is known, and fills it from disk.

numpy only.
"""
from __future__ import annotations

import errno
import tempfile

import numpy as np

from ..errors import ResourceError

#: column -> (dtype, shape of one row as a function of P, the pair slots per cube)
COLUMNS = {
    "coords": (np.int32, lambda P: (3,)),
    "cube": (np.int32, lambda P: ()),
    "core": (np.bool_, lambda P: ()),
    "probs": (np.float16, lambda P: (P,)),
    "rays": (np.int32, lambda P: (2 * P,)),
    "colors": (np.uint8, lambda P: (3,)),
}


def row_bytes(P: int) -> int:
    """Bytes of one candidate voxel's row, all columns together."""
    return sum(np.dtype(dt).itemsize * int(np.prod(shape(P), dtype=np.int64)) for dt, shape in COLUMNS.values())


class CandidateSpool:
    """Rows of candidate voxels, appended in order, held on disk until `read`.

    P: pair slots per cube; folder: where the temporary files go (None: the system's
    temporary folder). Use as a context manager: leaving it, normally or by an exception,
    closes and so removes the files."""

    def __init__(self, P: int, folder: str | None = None):
        self.P = int(P)
        self.folder = folder or tempfile.gettempdir()
        """Where the files are."""
        self.rows = 0
        """Rows appended so far."""
        self._files = {}
        try:
            for key in COLUMNS:
                self._files[key] = tempfile.TemporaryFile(prefix=".surfacenet-spool-", dir=folder)
        except BaseException:
            self.close()
            raise

    @property
    def nbytes(self) -> int:
        """Bytes spooled so far (what `read` will allocate)."""
        return self.rows * row_bytes(self.P)

    @property
    def closed(self) -> bool:
        return not self._files

    def append(self, **columns: np.ndarray) -> None:
        """Append m rows: one array per column of COLUMNS, each of m rows of its row shape
        (cast to the column's dtype)."""
        if self.closed:
            raise ValueError("the spool is closed")
        if set(columns) != set(COLUMNS):
            raise ValueError(f"append needs exactly the columns {', '.join(COLUMNS)}")
        m = None
        arrays = {}
        for key, (dtype, shape) in COLUMNS.items():
            a = np.ascontiguousarray(columns[key], dtype=dtype)
            if a.shape[1:] != shape(self.P) or (m is not None and len(a) != m):
                raise ValueError(f"column {key} has shape {a.shape}, expected ({m if m is not None else 'm'}, "
                                 f"{', '.join(map(str, shape(self.P)))})")
            m = len(a)
            arrays[key] = a
        ends = {key: f.tell() for key, f in self._files.items()}
        try:
            for key, a in arrays.items():
                self._files[key].write(memoryview(a.reshape(-1).view(np.uint8)))
        except OSError as e:
            self._rewind(ends)  # a failed append leaves the spool as it was
            if e.errno in (errno.ENOSPC, errno.EDQUOT):
                raise ResourceError(
                    f"the disk of {self.folder} is full: the candidate voxels found so far take "
                    f"{self.nbytes / 1e9:.2f} GB there; free some space, or use a larger voxel size or a smaller box"
                ) from None
            raise
        self.rows += m

    def _rewind(self, ends: dict) -> None:
        for key, f in self._files.items():
            try:
                f.seek(ends[key])
                f.truncate()
            except (OSError, AttributeError):
                pass

    def read(self) -> dict:
        """All rows so far: {column: (rows, *row shape) array}, each allocated once."""
        out = {}
        for key, (dtype, shape) in COLUMNS.items():
            a = np.empty((self.rows, *shape(self.P)), dtype)
            buf = memoryview(a.reshape(-1).view(np.uint8))
            f = self._files[key]
            f.flush()
            f.seek(0)
            done = 0
            while done < len(buf):
                n = f.readinto(buf[done:])
                if not n:
                    raise OSError(f"the candidate spool lost data ({key}: {done} of {len(buf)} bytes)")
                done += n
            f.seek(0, 2)
            out[key] = a
        return out

    def close(self) -> None:
        """Close and so remove the files (idempotent)."""
        files, self._files = self._files, {}
        for f in files.values():
            f.close()

    def __enter__(self) -> "CandidateSpool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
