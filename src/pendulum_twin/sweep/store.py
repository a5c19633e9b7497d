"""Where a sweep's results go: one file per chunk while it runs, one table at the end.

``results.parquet`` (or ``.csv``) is written from the parts in ``results.parquet.parts/``
(``manifest.json``: the specification's fingerprint, the chunk size, the number of runs;
``chunk-000012.npz``: the rows of chunk 12), which are removed once the table is
written; ``results.parquet.sweep.json`` beside the table keeps the fingerprint.  The
table carries its provenance (:meth:`.spec.Spec.metadata`: the specification, the package
version, the parameters' source and values, the columns' units) as ``df.attrs``: pandas
writes them into the Parquet's schema metadata (key ``PANDAS_ATTRS``, JSON) and
``pandas.read_parquet`` gives them back as ``.attrs``; a CSV starts with them as
``# key: JSON`` lines (:func:`read_table` reads them back).  A sweep
started again with the same specification reads the parts there are and computes only
the missing chunks; a table or parts of another specification are refused (an
:class:`~pendulum_twin.errors.OutputError`), never mixed in.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import OutputError
from ..outputs import COMMENT, parse_metadata

SUFFIXES = {".parquet": "parquet", ".pq": "parquet", ".csv": "csv"}


def table_format(path: str | Path) -> str:
    """``"parquet"`` or ``"csv"`` by the suffix, else an OutputError."""
    suffix = Path(path).suffix.lower()
    try:
        return SUFFIXES[suffix]
    except KeyError:
        raise OutputError(f"out: {path}: expected a .parquet or .csv file name", argument="out") from None


def check_table_output(out: str | Path, spec=None) -> Path:
    """The table's path checked before the sweep starts, as every command's output
    (:func:`pendulum_twin.outputs.check_output`: its folder must exist, it is not a folder
    nor a device, its suffix ``.parquet``/``.pq``/``.csv``), and not a file the
    specification reads (``spec.files``)."""
    from ..outputs import check_distinct, check_output
    p = check_output(out, "out", tuple(SUFFIXES))
    if spec is not None:
        check_distinct([("out", p)], [("a file of the specification", f) for f in getattr(spec, "files", ())])
    return p


class PartStore:
    """The parts of one sweep's results beside its final table ``out``.

    Parameters: out (the table's path), fingerprint (:meth:`Spec.fingerprint`), n_runs,
    chunk_size (used unless the parts already there were written with another; theirs
    is kept, so that a resumed sweep computes the same chunks).
    """

    def __init__(self, out: str | Path, fingerprint: str, n_runs: int, chunk_size: int):
        self.out = Path(out)
        self.format = table_format(self.out)
        self.fingerprint, self.n_runs = fingerprint, int(n_runs)
        self.parts = self.out.with_name(self.out.name + ".parts")
        self.sidecar = self.out.with_name(self.out.name + ".sweep.json")
        self.chunk_size = int(chunk_size)
        self.complete = False
        if self.out.exists():
            theirs = self._read_json(self.sidecar).get("fingerprint") if self.sidecar.exists() else None
            if theirs != fingerprint:
                why = "of another sweep specification" if theirs else "not written by this sweep (no " \
                      f"{self.sidecar.name} beside it)"
                raise OutputError(f"out {self.out}: holds results {why}; refusing to mix them: "
                                  "choose another --out or remove the file", argument="out")
            self.complete = True
            return
        manifest = self.parts / "manifest.json"
        if manifest.exists():
            m = self._read_json(manifest)
            if m.get("fingerprint") != fingerprint or m.get("n_runs") != self.n_runs:
                raise OutputError(f"out: {self.parts}/ holds the partial results of another sweep specification; "
                                  "refusing to mix them: choose another --out or remove that folder", argument="out")
            self.chunk_size = int(m["chunk_size"])
        else:
            try:
                self.parts.mkdir(parents=True, exist_ok=True)
                self._write_json(manifest, {"fingerprint": fingerprint, "n_runs": self.n_runs,
                                            "chunk_size": self.chunk_size})
            except OSError as exc:
                raise OutputError(f"out: cannot write {self.parts}/: {exc.strerror or exc}", argument="out") from None

    @staticmethod
    def _read_json(path: Path) -> dict:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise OutputError(f"out: {path}: unreadable ({exc}); remove it to start again", argument="out") from None

    @staticmethod
    def _write_json(path: Path, data: dict) -> None:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        os.replace(tmp, path)

    def _part(self, k: int) -> Path:
        return self.parts / f"chunk-{k:06d}.npz"

    def done(self) -> set[int]:
        """Indices of the chunks whose rows are on disk."""
        if self.complete or not self.parts.exists():
            return set()
        return {int(f.stem.split("-")[1]) for f in self.parts.glob("chunk-*.npz")}

    def write(self, k: int, cols: dict[str, np.ndarray]) -> None:
        """Write chunk ``k``'s rows (atomically: a sweep stopped mid-write leaves no half part)."""
        tmp = self.parts / f"tmp-{k:06d}.npz"  # not a chunk-*.npz until it is whole
        np.savez(tmp, **cols)
        os.replace(tmp, self._part(k))

    def read(self, k: int, rows: int, columns) -> dict[str, np.ndarray] | None:
        """Chunk ``k``'s rows, or None (it is computed again) if the part is unreadable or
        does not hold ``rows`` rows of ``columns``."""
        try:
            with np.load(self._part(k), allow_pickle=False) as z:
                cols = {name: z[name] for name in z.files}
        except Exception:  # noqa: BLE001 - a damaged part (truncated zip, junk, a bad member) is computed again
            return None
        if not isinstance(cols, dict):
            return None
        if set(cols) != set(columns) or any(len(v) != rows for v in cols.values()):
            return None
        return cols

    def read_table(self):
        """The finished table (a sweep whose table is already written)."""
        return read_table(self.out)

    def finish(self, df) -> None:
        """Write the table (atomically), its fingerprint beside it, and remove the parts."""
        tmp = self.out.with_name(self.out.name + ".tmp")
        try:
            if self.format == "parquet":
                from ..errors import require
                require("pyarrow", "sweep")
                df.to_parquet(tmp, index=False)  # df.attrs into the schema metadata (pandas >= 2.1)
            else:
                with open(tmp, "w", newline="") as f:
                    f.write(csv_metadata(df.attrs))
                    df.to_csv(f, index=False)
            os.replace(tmp, self.out)
            self._write_json(self.sidecar, {"fingerprint": self.fingerprint, "n_runs": self.n_runs})
        except OSError as exc:
            raise OutputError(f"out: cannot write {self.out}: {exc.strerror or exc}", argument="out") from None
        shutil.rmtree(self.parts, ignore_errors=True)


def csv_metadata(attrs: dict) -> str:
    """``# key: JSON`` lines of a table's attrs (one line each, exact on reading back)."""
    return "".join(f"{COMMENT} {k}: {json.dumps(v)}\n" for k, v in attrs.items())


def read_table(path: str | Path):
    """A sweep's table with its metadata in ``df.attrs`` (Parquet: pandas' own reading of
    the schema metadata; CSV: the ``#`` lines)."""
    import pandas as pd
    path = Path(path)
    if table_format(path) == "parquet":
        return pd.read_parquet(path)
    with open(path, newline="") as f:
        attrs = {k: json.loads(v) for k, v in parse_metadata(f).items()}
    df = pd.read_csv(path, comment=COMMENT)
    df.attrs.update(attrs)
    return df
