"""The actuator trace: one row per setpoint, with named columns.

Every phase that moves the jaws (the approach to contact, the squeeze
windows, the grip check, the stimulus streamer) keeps what it commanded
and what it measured as a :class:`Trace`.  Columns, one value per row:

================  =====================================================
``t_s``           when the command was sent (or the sample taken), s
``commanded_mm``  opening asked of the actuator, mm
``state_t_s``     time stamp of the state reading, s
``opening_mm``    measured opening, mm (NaN when unknown)
``effort``        measured effort in the device's unit (NaN when unknown)
================  =====================================================

Times are on the clock of whoever records the trace (the rig clock in the
loop, seconds from the start of the stream in the streamer).  A trace is
saved as a CSV table (:meth:`Trace.to_csv`, read back by
:meth:`Trace.from_csv`): two ``#`` comment lines (what it is, and the unit
of every column, the effort's being the device's), then a header row of the
column names and one row per setpoint, numbers written so they read back
exactly, ``nan`` where unknown::

    # palpate actuator trace: one row per setpoint
    # units: t_s=s, commanded_mm=mm, state_t_s=s, opening_mm=mm, effort=mA
    t_s,commanded_mm,state_t_s,opening_mm,effort
    0.0,42.0,0.0021,41.98,12.0

Older runs saved it in an ``.npz`` one array per column
(:meth:`Trace.to_arrays`, keys ``trace.t_s``, ``trace.commanded_mm``, ...),
read back by name (:meth:`Trace.from_arrays`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from typing import NamedTuple

import numpy as np

__all__ = ["TraceRow", "Trace", "TRACE_COLUMNS", "TRACE_UNITS", "CSV_TITLE"]


class TraceRow(NamedTuple):
    """One setpoint: what was commanded and what was measured (columns as in the module docstring)."""

    t_s: float
    commanded_mm: float
    state_t_s: float
    opening_mm: float
    effort: float


#: column names, in row order
TRACE_COLUMNS: tuple[str, ...] = TraceRow._fields
#: unit of each column; the effort's is the device's (given when the table is written)
TRACE_UNITS: dict[str, str] = {"t_s": "s", "commanded_mm": "mm", "state_t_s": "s", "opening_mm": "mm",
                               "effort": "device unit"}
#: first line of a trace table
CSV_TITLE = "# palpate actuator trace: one row per setpoint"
_UNITS_PREFIX = "# units: "


def _number(value: float | None) -> float:
    return math.nan if value is None else float(value)


class Trace:
    """A growing list of :class:`TraceRow` whose columns read as arrays.

    Parameters
    ----------
    rows : iterable of TraceRow or of 5-tuples, optional
        Initial rows (in :data:`TRACE_COLUMNS` order).
    """

    def __init__(self, rows: Iterable[Iterable[float | None]] = ()) -> None:
        self._rows: list[TraceRow] = [TraceRow(*(_number(v) for v in row)) for row in rows]

    # -- growing -------------------------------------------------------------------------
    def append(self, t_s: float, commanded_mm: float | None, state_t_s: float, opening_mm: float,
               effort: float) -> None:
        """Add one row (units as in :data:`TRACE_COLUMNS`; None, e.g. no command sent yet, is stored as NaN)."""
        self._rows.append(TraceRow(_number(t_s), _number(commanded_mm), _number(state_t_s), _number(opening_mm),
                                   _number(effort)))

    def extend(self, other: Trace) -> None:
        """Add every row of ``other``."""
        self._rows.extend(other._rows)

    # -- reading -------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._rows)

    def __bool__(self) -> bool:
        return bool(self._rows)

    def __iter__(self) -> Iterator[TraceRow]:
        return iter(self._rows)

    def __getitem__(self, index: int) -> TraceRow:
        return self._rows[index]

    def since(self, start: int) -> Trace:
        """The rows from index ``start`` on, as a new trace."""
        return Trace(self._rows[start:])

    def column(self, name: str) -> np.ndarray:
        """One column as a float array, shape (n,)."""
        if name not in TRACE_COLUMNS:
            raise KeyError(f"no trace column {name!r} (columns: {', '.join(TRACE_COLUMNS)})")
        i = TRACE_COLUMNS.index(name)
        return np.fromiter((row[i] for row in self._rows), dtype=float, count=len(self._rows))

    @property
    def t_s(self) -> np.ndarray:
        """Command (or sample) times, s, shape (n,)."""
        return self.column("t_s")

    @property
    def commanded_mm(self) -> np.ndarray:
        """Commanded openings, mm, shape (n,)."""
        return self.column("commanded_mm")

    @property
    def state_t_s(self) -> np.ndarray:
        """Time stamps of the readings, s, shape (n,)."""
        return self.column("state_t_s")

    @property
    def opening_mm(self) -> np.ndarray:
        """Measured openings, mm, shape (n,) (NaN: unknown)."""
        return self.column("opening_mm")

    @property
    def effort(self) -> np.ndarray:
        """Measured efforts, device unit, shape (n,) (NaN: unknown)."""
        return self.column("effort")

    # -- saving ---------------------------------------------------------------------------
    def to_arrays(self, prefix: str = "trace") -> dict[str, np.ndarray]:
        """One float array per column, keyed ``<prefix>.<column>`` (for an ``.npz``)."""
        return {f"{prefix}.{name}": self.column(name) for name in TRACE_COLUMNS}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str = "trace") -> Trace:
        """The trace saved by :meth:`to_arrays` (``arrays``: e.g. an ``np.load`` result).

        Raises
        ------
        KeyError
            When a column is missing.
        """
        columns = [np.asarray(arrays[f"{prefix}.{name}"], dtype=float).ravel() for name in TRACE_COLUMNS]
        return cls(zip(*columns))

    def to_csv(self, effort_unit: str = TRACE_UNITS["effort"]) -> str:
        """The trace as a CSV table with named columns and their units (format in the module docstring).

        Parameters
        ----------
        effort_unit : str
            The device's effort unit (``N``, ``mA``, ``%``), written in the units line.
        """
        units = dict(TRACE_UNITS, effort=effort_unit.replace(",", ";").strip() or TRACE_UNITS["effort"])
        lines = [CSV_TITLE, _UNITS_PREFIX + ", ".join(f"{name}={units[name]}" for name in TRACE_COLUMNS),
                 ",".join(TRACE_COLUMNS)]
        lines += [",".join(repr(float(v)) for v in row) for row in self._rows]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_csv(cls, text: str, *, source: str = "trace") -> tuple[Trace, dict[str, str]]:
        """The trace and the column units of a table written by :meth:`to_csv`.

        Columns are found by name in the header row, so a table with its
        columns reordered, or with more columns, reads the same.

        Raises
        ------
        ValueError
            A missing column or a cell that is not a number (naming ``source`` and the line).
        """
        units: dict[str, str] = {}
        header: list[str] | None = None
        columns: list[int] = []
        rows = []
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            if line.startswith("#"):
                if line.startswith(_UNITS_PREFIX):
                    for item in line[len(_UNITS_PREFIX):].split(","):
                        name, _, unit = item.strip().partition("=")
                        units[name.strip()] = unit.strip()
                continue
            cells = [c.strip() for c in line.split(",")]
            if header is None:
                header = cells
                missing = [name for name in TRACE_COLUMNS if name not in header]
                if missing:
                    raise ValueError(f"{source}:{number}: trace table lacks column(s) {', '.join(missing)}")
                columns = [header.index(name) for name in TRACE_COLUMNS]
                continue
            try:
                rows.append([float(cells[i]) for i in columns])
            except (ValueError, IndexError):
                raise ValueError(f"{source}:{number}: not a row of {len(header)} numbers: {line[:60]!r}") from None
        if header is None:
            raise ValueError(f"{source}: no header row (expected {','.join(TRACE_COLUMNS)})")
        return cls(rows), {name: units.get(name, TRACE_UNITS[name]) for name in TRACE_COLUMNS}

    @classmethod
    def concatenate(cls, traces: Iterable[Trace]) -> Trace:
        """All rows of ``traces`` in order."""
        out = cls()
        for trace in traces:
            out.extend(trace)
        return out

    def __repr__(self) -> str:
        return f"Trace({len(self)} rows)"
